//! Recordings as training data: the adapter between the dataset crate (`dropj-dataset`, MCAP
//! episodes) and the trainer.
//!
//! [`Recordings`] indexes the episodes without reading their frames and loads one episode at a
//! time when training asks for it (an [`EpisodeSource`]), so training holds a bounded amount of
//! frames whatever the size of the recordings (see `data::TrainData`); `eval` reads only the
//! held-out episodes it scores. [`load_recordings`] reads everything into memory (for tools
//! such as `examples/vae_step_speed.rs`). The trainer never reads MCAP itself; episodes the
//! dataset skipped as incomplete are reported, not trained on.

use std::path::PathBuf;

use anyhow::Context;
use dropj_dataset::{Dataset, EpisodeRef};

use crate::data::{EpisodeData, EpisodeSource, PreparedEpisode, prepare_owned};

/// The complete episodes of a set of recordings, read on demand.
#[derive(Debug, Clone)]
pub struct Recordings {
    dataset: Dataset,
    refs: Vec<EpisodeRef>,
}

impl Recordings {
    /// Indexes the recordings at `paths` (files or directories of `*.mcap`), in the dataset's
    /// order (so a seeded split is the same on every call); refuses a set without a complete
    /// episode and logs every episode the dataset skipped.
    pub fn open(paths: &[PathBuf]) -> anyhow::Result<Recordings> {
        let dataset = Dataset::open(paths).context("opening recordings")?;
        for s in dataset.skipped() {
            tracing::warn!(
                file = %s.file.display(),
                env = s.env_index,
                seed = s.seed,
                "episode skipped by the dataset: {}",
                s.reason
            );
        }
        let refs = dataset.episodes().to_vec();
        if refs.is_empty() {
            anyhow::bail!("no complete episodes in {paths:?}");
        }
        Ok(Recordings { dataset, refs })
    }

    /// Reads episode `i` (frames as recorded).
    pub fn episode(&self, i: usize) -> anyhow::Result<EpisodeData> {
        let r = &self.refs[i];
        let ep = self.dataset.load(r).with_context(|| name(r))?;
        Ok(EpisodeData {
            name: name(r),
            width: ep.width as usize,
            height: ep.height as usize,
            frames: ep.frames,
            actions: ep
                .actions
                .iter()
                .map(|a| [a.steer, a.gas, a.brake])
                .collect(),
        })
    }
}

fn name(r: &EpisodeRef) -> String {
    format!("{}#env{}-seed{}", r.file.display(), r.env_index, r.seed)
}

impl EpisodeSource for Recordings {
    fn len(&self) -> usize {
        self.refs.len()
    }

    fn frame_count(&self, i: usize) -> usize {
        self.refs[i].n_steps as usize + 1
    }

    fn load(&self, i: usize, size: usize) -> Result<PreparedEpisode, String> {
        let ep = self.episode(i).map_err(|e| format!("{e:#}"))?;
        prepare_owned(ep, size)
    }
}

/// Loads every episode of the recordings at `paths` into memory, in the dataset's order.
pub fn load_recordings(paths: &[PathBuf]) -> anyhow::Result<Vec<EpisodeData>> {
    let rec = Recordings::open(paths)?;
    (0..rec.refs.len()).map(|i| rec.episode(i)).collect()
}
