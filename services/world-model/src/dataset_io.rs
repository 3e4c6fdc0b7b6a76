//! Loading recordings into [`EpisodeData`]: the adapter between the dataset crate
//! (`dropj-dataset`, MCAP episodes) and the trainer's in-memory episodes.
//!
//! The trainer never reads MCAP itself; this file only maps the dataset crate's episodes
//! (episodes the dataset skipped as incomplete are reported, not trained on).

use std::path::PathBuf;

use anyhow::Context;
use dropj_dataset::Dataset;

use crate::data::EpisodeData;

/// Loads every episode of the recordings at `paths` (files or directories of `*.mcap`), in
/// the dataset's order (so a seeded split is the same on every call).
pub fn load_recordings(paths: &[PathBuf]) -> anyhow::Result<Vec<EpisodeData>> {
    let ds = Dataset::open(paths).context("opening recordings")?;
    for s in ds.skipped() {
        tracing::warn!(
            file = %s.file.display(),
            env = s.env_index,
            seed = s.seed,
            "episode skipped by the dataset: {}",
            s.reason
        );
    }
    let refs = ds.episodes().to_vec();
    if refs.is_empty() {
        anyhow::bail!("no complete episodes in {paths:?}");
    }
    refs.iter()
        .map(|r| {
            let ep = ds.load(r).with_context(|| {
                format!("{} env {} seed {}", r.file.display(), r.env_index, r.seed)
            })?;
            Ok(EpisodeData {
                name: format!("{}#env{}-seed{}", r.file.display(), r.env_index, r.seed),
                width: ep.width as usize,
                height: ep.height as usize,
                frames: ep.frames,
                actions: ep
                    .actions
                    .iter()
                    .map(|a| [a.steer, a.gas, a.brake])
                    .collect(),
            })
        })
        .collect()
}
