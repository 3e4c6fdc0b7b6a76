//! Loading recordings into [`EpisodeData`]: the adapter between the dataset crate
//! (`dropj-dataset`, MCAP episodes) and the trainer's in-memory episodes.
//!
//! The trainer never reads MCAP itself; this file only maps the dataset crate's episodes.

use std::path::PathBuf;

use crate::data::EpisodeData;

/// Loads every episode of the recordings at `paths` (files or directories of `*.mcap`).
pub fn load_recordings(paths: &[PathBuf]) -> anyhow::Result<Vec<EpisodeData>> {
    anyhow::bail!(
        "reading recordings needs the dropj-dataset crate, which is not wired in yet \
         ({} paths given); use --synthetic N meanwhile",
        paths.len()
    )
}
