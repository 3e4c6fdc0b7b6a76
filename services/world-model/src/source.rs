//! Where training and evaluation read episodes from: synthetic action-driven episodes in
//! memory, or MCAP recordings indexed and read one episode at a time (feature `recordings`).

use std::path::PathBuf;

use anyhow::bail;
use clap::Args;

use crate::data::{EpisodeSource, synthetic_episodes};

/// Synthetic episodes instead of recordings (tests and demos).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Synthetic {
    /// How many.
    pub episodes: usize,
    /// Steps per episode.
    pub steps: usize,
    /// Seed of the data.
    pub seed: u64,
}

/// The episodes to work on at the model's `size`: `synthetic` ones when given, else the
/// recordings at `data` (files or folders of `*.mcap`).
pub fn open(
    data: &[PathBuf],
    synthetic: Option<Synthetic>,
    size: usize,
) -> anyhow::Result<Box<dyn EpisodeSource>> {
    if let Some(s) = synthetic {
        return Ok(Box::new(synthetic_episodes(
            s.episodes, s.steps, size, s.seed,
        )));
    }
    if data.is_empty() {
        bail!("give --data <recordings…> or --synthetic <episodes>");
    }
    open_recordings(data)
}

#[cfg(feature = "recordings")]
fn open_recordings(paths: &[PathBuf]) -> anyhow::Result<Box<dyn EpisodeSource>> {
    Ok(Box::new(crate::dataset_io::Recordings::open(paths)?))
}

#[cfg(not(feature = "recordings"))]
fn open_recordings(paths: &[PathBuf]) -> anyhow::Result<Box<dyn EpisodeSource>> {
    bail!(
        "this build cannot read recordings ({} paths given): rebuild with \
         `--features recordings`, or use --synthetic N",
        paths.len()
    )
}

/// Where the episodes come from: recordings, or synthetic episodes.
#[derive(Args, Debug, Clone)]
pub struct DataArgs {
    /// MCAP recordings: files or directories of *.mcap (needs the dataset crate; see README).
    #[arg(long = "data", num_args = 1..)]
    pub data: Vec<PathBuf>,
    /// Instead of recordings, generate this many synthetic action-driven episodes.
    #[arg(long)]
    pub synthetic: Option<usize>,
    /// Steps per synthetic episode.
    #[arg(long, default_value_t = 300)]
    pub synthetic_steps: usize,
    /// Seed of the synthetic data.
    #[arg(long, default_value_t = 0)]
    pub synthetic_seed: u64,
}

impl DataArgs {
    /// The episodes to work on: synthetic ones in memory, or recordings indexed and read one
    /// episode at a time.
    pub fn open(&self, size: usize) -> anyhow::Result<Box<dyn EpisodeSource>> {
        open(
            &self.data,
            self.synthetic.map(|n| Synthetic {
                episodes: n,
                steps: self.synthetic_steps,
                seed: self.synthetic_seed,
            }),
            size,
        )
    }

    /// What `--check-args` reports: paths that must exist.
    pub fn problems(&self) -> Vec<String> {
        if self.synthetic.is_some() {
            return Vec::new();
        }
        if self.data.is_empty() {
            return vec!["give --data <recordings…> or --synthetic <episodes>".into()];
        }
        self.data
            .iter()
            .filter(|p| !p.exists())
            .map(|p| format!("--data {}: no such file or directory", p.display()))
            .collect()
    }
}
