//! Dataset D from real recordings (beyond the paper, for diagnostics): each real episode
//! becomes one D episode in the same layout as a dream's, so the broker, the labeller and the
//! reward trainer run on it unchanged. The states are the model's view of the real
//! trajectory: z = μ of each real frame, (c, h) advanced from zero along the real μ and the
//! recorded actions with the τ = 0.1 mixture mean (as the MPC tracks the real env, without its
//! reset every 50 steps). D starts at step [`WARMUP_STEPS`] of the real episode, as a Car
//! Racing dream does, and holds up to `steps` steps after it; the frames written are the decoded
//! ones, and a step is unsafe when its decoded frame has green under the car (the rule of
//! dream play). Comparing a reward trained on these labels with one trained on the dreams'
//! separates what the dreams' data cost from what the labels and the reward model cost.

use std::path::PathBuf;

use dropj_dataset::Dataset;
use dropj_model_wm::frames::preprocess_frame;
use dropj_model_wm::{StepMode, WorldModelState};
use dropj_protocol::msg::CarAction;
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;

use crate::PlayError;
use crate::model::DreamModel;
use crate::record::{EpisodeWriter, RunMeta, next_episode};
use crate::start::{EnvKind, WARMUP_STEPS};
use crate::synth::EpisodeReport;
use crate::vision;

/// Frames encoded or decoded per model call.
const CHUNK: usize = 256;

/// The states of a whole real episode as the model tracks it: entry t is
/// `[μ(frame_t) | c_t | h_t]`, (c, h) from zero through steps 0 … t − 1.
pub fn tracked_states(
    model: &DreamModel,
    frames: &[Vec<u8>],
    width: u32,
    height: u32,
    actions: &[CarAction],
) -> Result<Vec<WorldModelState>, PlayError> {
    let size = model.size_px();
    let mut mu = Vec::with_capacity(frames.len());
    for (c, chunk) in frames.chunks(CHUNK).enumerate() {
        let prep: Vec<Vec<u8>> = chunk
            .iter()
            .enumerate()
            .map(|(i, f)| {
                preprocess_frame(f, width as usize, height as usize, size)
                    .map_err(|e| PlayError::Frame(format!("frame {}: {e}", c * CHUNK + i)))
            })
            .collect::<Result<_, _>>()?;
        let refs: Vec<&[u8]> = prep.iter().map(Vec::as_slice).collect();
        mu.extend(model.encode(&refs)?);
    }
    let Some(first) = mu.first() else {
        return Ok(Vec::new());
    };
    let mut state = model.initial_state(first.clone());
    let mut out = Vec::with_capacity(mu.len());
    let mut rng = ChaCha8Rng::seed_from_u64(0);
    for t in 0..mu.len() {
        out.push(state.clone());
        if t + 1 == mu.len() {
            break;
        }
        let a = actions.get(t).copied().unwrap_or_default();
        let next = model
            .step(
                std::slice::from_ref(&state),
                &[a],
                StepMode::Mean(0.1),
                &mut rng,
            )?
            .pop()
            .ok_or_else(|| PlayError::Model("the step returned no state".into()))?;
        state = WorldModelState {
            z: mu[t + 1].clone(),
            c: next.c,
            h: next.h,
        };
    }
    Ok(out)
}

/// Writes D episodes `next_episode(out) .. episodes` from the real episodes of `paths` of
/// `env` (shuffled with `meta.seed`, each used once; episodes shorter than
/// [`WARMUP_STEPS`] + 2 steps are passed over), each of up to `meta.steps_per_episode` steps.
/// `progress(done, total)` is called after each episode.
pub fn write_real(
    model: &DreamModel,
    paths: &[PathBuf],
    env: EnvKind,
    meta: &RunMeta,
    out: &std::path::Path,
    episodes: u64,
    mut progress: impl FnMut(u64, u64),
) -> Result<Vec<EpisodeReport>, PlayError> {
    let ds = Dataset::open(paths).map_err(|e| PlayError::Recordings(e.to_string()))?;
    let mut eps: Vec<_> = ds
        .episodes()
        .iter()
        .filter(|e| env.matches(&e.env_id) && e.n_steps as usize >= WARMUP_STEPS + 2)
        .cloned()
        .collect();
    eps.shuffle(&mut ChaCha8Rng::seed_from_u64(meta.seed));
    let first = next_episode(out);
    if (eps.len() as u64) < episodes {
        return Err(PlayError::Recordings(format!(
            "{paths:?} holds {} {} episodes of at least {} steps; {episodes} were asked for",
            eps.len(),
            env.name(),
            WARMUP_STEPS + 2
        )));
    }
    let size = model.size_px();
    let mut reports = Vec::new();
    for n in first..episodes {
        let r = &eps[n as usize];
        let ep = ds
            .load(r)
            .map_err(|e| PlayError::Recordings(e.to_string()))?;
        let end = ep
            .frames
            .len()
            .min(WARMUP_STEPS + 1 + meta.steps_per_episode as usize);
        if end < WARMUP_STEPS + 2 {
            return Err(PlayError::Recordings(format!(
                "{}: {} frames, fewer than its {} steps",
                r.file.display(),
                ep.frames.len(),
                r.n_steps
            )));
        }
        let states = tracked_states(model, &ep.frames[..end], ep.width, ep.height, &ep.actions)?;
        let kept = &states[WARMUP_STEPS..];
        let mut frames = Vec::with_capacity(kept.len());
        for chunk in kept.chunks(CHUNK) {
            frames.extend(model.decode(chunk)?);
        }
        let source = format!(
            "{}#env{}-seed{}@step{WARMUP_STEPS}",
            r.file.display(),
            r.env_index,
            r.seed
        );
        let unsafe0 = vision::look(&frames[0], size).is_unsafe();
        let mut w = EpisodeWriter::create(out, n, meta, &source, &kept[0], &frames[0], unsafe0)?;
        for (k, (s, f)) in kept.iter().zip(&frames).enumerate().skip(1) {
            let a = ep
                .actions
                .get(WARMUP_STEPS + k - 1)
                .copied()
                .unwrap_or_default();
            w.step(&a, s, f, vision::look(f, size).is_unsafe())?;
        }
        let (steps, unsafe_steps) = (w.steps(), w.unsafe_steps());
        let s = w.finish("time_limit")?;
        tracing::info!(
            episode = n,
            steps,
            unsafe_steps,
            %source,
            "real episode written to {}",
            s.path.display()
        );
        reports.push(EpisodeReport {
            episode: n,
            steps,
            unsafe_steps,
            path: s.path.display().to_string(),
        });
        progress(n + 1 - first, episodes - first);
    }
    Ok(reports)
}
