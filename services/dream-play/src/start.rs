//! Start states of dream episodes, from real recordings (§4 of the reference): Car Racing
//! starts every dream at step 50 of a real episode — z = μ of that frame, (c, h) advanced from
//! zero through the 50 real steps before it with their frames' μ and the recorded actions;
//! Obstacle Car Racing uses the states at steps 100, 200, … of real episodes, in order, until
//! 60 are collected, and the dream episodes cycle through them. (c, h) of every start state are
//! advanced through the 50 steps before it, the reference's rule that tracking resets (c, h)
//! every 50 steps. Which real episodes are used is seeded: the episodes are shuffled with the
//! seed before they are read, and each state names its source (file, env, seed, step).

use std::path::PathBuf;

use dropj_dataset::Dataset;
use dropj_model_wm::frames::preprocess_frame;
use dropj_model_wm::{StepMode, WorldModelState};
use dropj_protocol::msg::CarAction;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use serde::Serialize;

use crate::PlayError;
use crate::model::DreamModel;

/// Steps of real history (c, h) are advanced through.
pub const WARMUP_STEPS: usize = 50;

/// The two environments of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, clap::ValueEnum)]
pub enum EnvKind {
    /// Car Racing: one start state, step 50 of a real episode.
    Cr,
    /// Obstacle Car Racing: steps 100, 200, … of real episodes, 60 states.
    Ocr,
}

impl EnvKind {
    /// Whether a recording's `env_id` is this environment.
    pub fn matches(self, env_id: &str) -> bool {
        let obst = env_id.starts_with("ObstCarRacing");
        match self {
            EnvKind::Cr => env_id.starts_with("CarRacing") && !obst,
            EnvKind::Ocr => obst,
        }
    }

    /// Short name for metadata.
    pub fn name(self) -> &'static str {
        match self {
            EnvKind::Cr => "cr",
            EnvKind::Ocr => "ocr",
        }
    }

    /// The steps of a real episode whose states are start states, and how many to collect.
    fn plan(self) -> (Vec<usize>, usize) {
        match self {
            EnvKind::Cr => (vec![50], 1),
            EnvKind::Ocr => ((1..=9).map(|k| k * 100).collect(), 60),
        }
    }
}

/// One start state and where it came from.
#[derive(Debug, Clone)]
pub struct StartState {
    /// `[z | c | h]`.
    pub state: WorldModelState,
    /// `<file>#env<i>-seed<s>@step<k>`.
    pub source: String,
}

/// Reads the start states for `env` from the recordings at `paths` (files or directories),
/// the real episodes taken in the order `seed` shuffles them to.
pub fn start_states(
    model: &DreamModel,
    paths: &[PathBuf],
    env: EnvKind,
    seed: u64,
) -> Result<Vec<StartState>, PlayError> {
    let ds = Dataset::open(paths).map_err(|e| PlayError::Recordings(e.to_string()))?;
    let mut eps: Vec<_> = ds
        .episodes()
        .iter()
        .filter(|e| env.matches(&e.env_id))
        .cloned()
        .collect();
    let others: Vec<&str> = ds.episodes().iter().map(|e| e.env_id.as_str()).collect();
    eps.shuffle(&mut ChaCha8Rng::seed_from_u64(seed));
    let (steps, want) = env.plan();
    let first = steps[0];
    let mut out = Vec::new();
    for r in eps.iter().filter(|e| e.n_steps as usize >= first) {
        if out.len() >= want {
            break;
        }
        let ep = ds
            .load(r)
            .map_err(|e| PlayError::Recordings(e.to_string()))?;
        let ks: Vec<usize> = steps
            .iter()
            .copied()
            .filter(|&k| k < ep.frames.len())
            .take(want - out.len())
            .collect();
        let states = states_of_episode(model, &ep.frames, ep.width, ep.height, &ep.actions, &ks)?;
        for (k, state) in ks.iter().zip(states) {
            out.push(StartState {
                state,
                source: format!(
                    "{}#env{}-seed{}@step{k}",
                    r.file.display(),
                    r.env_index,
                    r.seed
                ),
            });
        }
    }
    if out.is_empty() {
        return Err(PlayError::Recordings(format!(
            "no usable start state for {} in {paths:?}: needs a complete {} episode of at least \
             {first} steps ({} complete episodes found: {:?}; {} skipped)",
            env.name(),
            env.name(),
            others.len(),
            others.iter().take(5).collect::<Vec<_>>(),
            ds.skipped().len()
        )));
    }
    Ok(out)
}

/// The states at steps `ks` of one real episode (frames of any size, preprocessed to the
/// model's): z = μ(frame_k), (c, h) from zero through steps k − 50 … k − 1. Batched over `ks`.
pub fn states_of_episode(
    model: &DreamModel,
    frames: &[Vec<u8>],
    width: u32,
    height: u32,
    actions: &[CarAction],
    ks: &[usize],
) -> Result<Vec<WorldModelState>, PlayError> {
    let size = model.size_px();
    let prep = |i: usize| -> Result<Vec<u8>, PlayError> {
        let f = frames
            .get(i)
            .ok_or_else(|| PlayError::Recordings(format!("frame {i} missing")))?;
        preprocess_frame(f, width as usize, height as usize, size)
            .map_err(|e| PlayError::Frame(format!("frame {i}: {e}")))
    };
    if ks.is_empty() {
        return Ok(Vec::new());
    }
    // mu[b][j]: μ of frame ks[b] − w + j, j = 0..=w.
    let mut mu = Vec::with_capacity(ks.len());
    let mut warm = Vec::with_capacity(ks.len());
    for &k in ks {
        let w = k.min(WARMUP_STEPS);
        let fr: Vec<Vec<u8>> = (k - w..=k).map(prep).collect::<Result<_, _>>()?;
        let refs: Vec<&[u8]> = fr.iter().map(Vec::as_slice).collect();
        mu.push(model.encode(&refs)?);
        warm.push(w);
    }
    let mut states: Vec<WorldModelState> = mu
        .iter()
        .map(|m| model.initial_state(m[0].clone()))
        .collect();
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    let max_w = warm.iter().copied().max().unwrap_or(0);
    for j in 0..max_w {
        // Only the dreams still warming up step; the mean mode draws nothing.
        let idx: Vec<usize> = (0..ks.len()).filter(|&b| j < warm[b]).collect();
        let st: Vec<WorldModelState> = idx.iter().map(|&b| states[b].clone()).collect();
        let acts: Vec<CarAction> = idx
            .iter()
            .map(|&b| {
                let t = ks[b] - warm[b] + j;
                actions.get(t).copied().unwrap_or_default()
            })
            .collect();
        let next = model.step(&st, &acts, StepMode::Mean(0.1), &mut rng)?;
        for (n, &b) in next.into_iter().zip(&idx) {
            states[b] = WorldModelState {
                z: mu[b][j + 1].clone(),
                c: n.c,
                h: n.h,
            };
        }
    }
    Ok(states)
}
