//! Dream play (step 2 of the paper): a person in the browser, or a synthetic player headless,
//! drives inside the learned world model, and every step is stored with its dream state as
//! dataset D.
//!
//! The world model is embedded (`model.rs`, on `dropj-world-model`'s in-process API); start
//! states come from real recordings (`start.rs`); `session.rs` opens episodes and steps them in
//! batches; `record.rs` writes D as ROS 2 MCAP; `vision` (the `dropj-vision` crate's
//! `look`) is what a player may see in a decoded frame; `synth.rs` is the synthetic player; `keys.rs` the reference key map and the
//! [−1, 1] action scaling; `web.rs` the browser page; `setup.rs` the commands' flags and steps
//! (checks, the model and run of a session, the summaries). Nothing here opens the bus: the
//! binary's `serve.rs` checks a running world-model service's model version.

pub mod keys;
pub mod model;
pub mod real;
pub mod record;
pub mod session;
pub mod setup;
pub mod start;
pub mod synth;
pub use dropj_vision::look as vision;
pub mod web;

use std::path::PathBuf;

/// Errors of dream play.
#[derive(Debug, thiserror::Error)]
pub enum PlayError {
    /// The checkpoint could not be loaded.
    #[error("checkpoint {path}: {why}")]
    Checkpoint {
        /// Directory given.
        path: PathBuf,
        /// What failed.
        why: String,
    },
    /// The model failed on an input.
    #[error("world model: {0}")]
    Model(String),
    /// A frame of the wrong size or shape.
    #[error("frame: {0}")]
    Frame(String),
    /// Recordings without a usable start state, or unreadable.
    #[error("recordings: {0}")]
    Recordings(String),
    /// Writing D failed.
    #[error("writing dataset D: {0}")]
    Write(String),
    /// The page could not be served, or a setting of the browser session is out of range.
    #[error("browser play: {0}")]
    Web(String),
}
