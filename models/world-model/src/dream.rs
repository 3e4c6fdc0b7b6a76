//! The dream environment: the world model behind the same `reset`/`step` contract as the
//! simulator (`dropj_env::Env`). The observation is the decoded rgb8 frame; the info is the
//! dream state `{ z, c, h }` after the step, so dream trajectories store it for the reward
//! model. Reward is 0 and episodes end only at the time limit, as in the original dream.
//!
//! Initial states are given (e.g. the encoded state of a real frame after 50 steps, as the
//! original's `default_init_obs`); `reset(seed)` picks one by seed and seeds the sampler, so a
//! seed and an action sequence reproduce the same dream. Batching many dreams at once is
//! [`crate::model::WorldModel::step`]'s job; this env is one dream.

use burn::prelude::*;
use dropj_env::{EndReason, Env, EnvError, EnvSpec, Step, validate_action};
use dropj_protocol::msg::CarAction;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::frames::tensor_to_frames;
use crate::model::{StepMode, WorldModel, WorldModelState};

/// One dream, stepped like the simulator.
pub struct DreamEnv {
    model: WorldModel,
    device: Device,
    init_states: Vec<WorldModelState>,
    mode: StepMode,
    max_steps: u32,
    size: usize,
    state: Option<WorldModelState>,
    steps: u32,
    rng: ChaCha8Rng,
}

impl DreamEnv {
    /// A dream env over `model` (an inference copy) starting from one of `init_states`.
    pub fn new(
        model: WorldModel,
        device: Device,
        init_states: Vec<WorldModelState>,
        mode: StepMode,
        max_steps: u32,
    ) -> Result<DreamEnv, EnvError> {
        if init_states.is_empty() {
            return Err(EnvError::Setup(
                "a dream needs at least one initial state".into(),
            ));
        }
        let size = model.vae.size_px;
        Ok(DreamEnv {
            model,
            device,
            init_states,
            mode,
            max_steps,
            size,
            state: None,
            steps: 0,
            rng: ChaCha8Rng::seed_from_u64(0),
        })
    }

    /// The current dream state (after the last reset or step).
    pub fn state(&self) -> Option<&WorldModelState> {
        self.state.as_ref()
    }

    fn decode(&self, z: &[f32]) -> Result<Vec<u8>, EnvError> {
        let zt = Tensor::from_data(TensorData::new(z.to_vec(), [1, z.len()]), &self.device);
        let mut frames = tensor_to_frames(self.model.decode(zt))
            .map_err(|e| EnvError::Setup(format!("decode failed: {e}")))?;
        frames
            .pop()
            .ok_or_else(|| EnvError::Setup("decoder returned no frame".into()))
    }
}

impl Env for DreamEnv {
    type Obs = Vec<u8>;
    type Info = WorldModelState;

    fn spec(&self) -> EnvSpec {
        EnvSpec {
            id: "dream".into(),
            obs_width: self.size as u32,
            obs_height: self.size as u32,
            max_episode_steps: self.max_steps,
            dt_secs: 0.02,
        }
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Vec<u8>, WorldModelState), EnvError> {
        let seed = seed.unwrap_or(0);
        self.rng = ChaCha8Rng::seed_from_u64(seed);
        let s = self.init_states[(seed % self.init_states.len() as u64) as usize].clone();
        let frame = self.decode(&s.z)?;
        self.state = Some(s.clone());
        self.steps = 0;
        Ok((frame, s))
    }

    fn step(&mut self, action: &CarAction) -> Result<Step<Vec<u8>, WorldModelState>, EnvError> {
        validate_action(action)?;
        let Some(s) = self.state.take() else {
            return Err(EnvError::NeedsReset("dream not reset or episode over"));
        };
        let batch = self
            .model
            .batch_from_states(std::slice::from_ref(&s), &self.device)
            .map_err(|e| EnvError::Setup(e.to_string()))?;
        let a = Tensor::from_data(
            TensorData::new(vec![action.steer, action.gas, action.brake], [1, 3]),
            &self.device,
        );
        let next = self
            .model
            .step(batch, a, self.mode, &mut self.rng)
            .map_err(|e| EnvError::Setup(e.to_string()))?;
        let next = self
            .model
            .states_from_batch(next)
            .map_err(|e| EnvError::Setup(e.to_string()))?
            .pop()
            .ok_or_else(|| EnvError::Setup("empty batch".into()))?;
        let frame = self.decode(&next.z)?;
        self.steps += 1;
        let end = (self.steps >= self.max_steps).then_some(EndReason::TimeLimit);
        if end.is_none() {
            self.state = Some(next.clone());
        }
        Ok(Step {
            obs: frame,
            reward: 0.0,
            end,
            info: next,
        })
    }
}

/// For each dream step j of one rollout (`dream`: `[H, d]` latents, step j predicting real step
/// j + 1), the real step k whose latent in `real` (`[K, d]`, real\[0\] the rollout's start) is
/// nearest in squared distance (the first of equals). A dream that keeps pace with the real
/// future matches k = j + 1; one that lags behind it (the ground moves too slowly, the bend
/// arrives late) matches less.
pub fn matched_steps(dream: &[f32], real: &[f32], d: usize) -> Vec<usize> {
    if d == 0 {
        return Vec::new();
    }
    dream
        .chunks_exact(d)
        .map(|z| {
            let mut best = (0usize, f32::INFINITY);
            for (k, m) in real.chunks_exact(d).enumerate() {
                let e: f32 = z.iter().zip(m).map(|(a, b)| (a - b) * (a - b)).sum();
                if e < best.1 {
                    best = (k, e);
                }
            }
            best.0
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ArchConfig;

    #[test]
    fn dream_env_passes_the_env_conformance_check() {
        let device = Device::flex();
        let mut arch = ArchConfig::quick();
        arch.mdn.hidden = 16;
        let model = WorldModel::new(&arch, &device).expect("model");
        let init = vec![
            model.initial_state(vec![0.0; 32]),
            model.initial_state(vec![0.5; 32]),
        ];
        let mut env = DreamEnv::new(model, device, init, StepMode::Sample(1.0), 8).expect("env");
        let problems = dropj_env::check_env(&mut env, 3, 10, |a, b| a == b);
        assert!(problems.is_empty(), "{problems:?}");
        let (obs, s) = env.reset(Some(1)).expect("reset");
        assert_eq!(obs.len(), 84 * 84 * 3);
        assert_eq!(s.z, vec![0.5; 32]);
        let step = env
            .step(&CarAction {
                steer: 0.0,
                gas: 1.0,
                brake: 0.0,
            })
            .expect("step");
        assert_eq!(step.info.c.len(), 16);
        assert_ne!(step.info.z, s.z);
    }
}
