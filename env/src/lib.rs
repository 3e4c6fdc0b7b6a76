//! The environment contract of dropj: `reset(seed, options) → (obs, info)` and
//! `step(action) → Step { obs, reward, terminated, truncated, end, info }`.
//!
//! The real simulator (Car Racing, Obstacle Car Racing) and the dream environment of the world
//! model implement the same trait, so dream play, query making, MPC and evaluation drive any of
//! them alike. Modelled on Gymnasium's `Env`: *terminated* (the task ended, e.g. the car left the
//! playfield) is distinct from *truncated* (the time limit), and why an episode ended is an enum,
//! never a bool.
//!
//! This crate knows nothing about the bus, rendering or physics: it only states the contract and
//! offers a conformance checker ([`check_env`]) that every env we ship runs in its tests, and
//! the action conventions every driver and model shares ([`keyboard`]: the reference key map and
//! the [−1, 1] action scaling).

pub mod keyboard;

use dropj_protocol::msg::CarAction;
use serde::{Deserialize, Serialize};

/// Why an episode ended. `None` in a [`Step`] means it goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
pub enum EndReason {
    /// The car left the playfield (|x| or |y| > PLAYFIELD): *terminated*.
    OutOfPlayfield,
    /// Every tile of the track was visited (only when the env is configured to stop on a lap):
    /// *terminated*.
    LapComplete,
    /// The step limit (1000 by default) was reached: *truncated*.
    TimeLimit,
}

impl EndReason {
    /// True when the task itself ended (Gymnasium's `terminated`); false for a time limit.
    pub fn is_terminal(self) -> bool {
        !matches!(self, EndReason::TimeLimit)
    }
}

/// What one `step` returns.
#[derive(Debug, Clone, PartialEq)]
pub struct Step<O, I> {
    /// The observation after the step.
    pub obs: O,
    /// The step reward (−1, 0 or +10 in the car envs).
    pub reward: f32,
    /// Why the episode ended on this step, if it did.
    pub end: Option<EndReason>,
    /// Per-step information (env specific).
    pub info: I,
}

impl<O, I> Step<O, I> {
    /// Gymnasium's `terminated`: the task ended (crash, out of the playfield, lap complete).
    pub fn terminated(&self) -> bool {
        self.end.is_some_and(EndReason::is_terminal)
    }
    /// Gymnasium's `truncated`: the episode was cut by the time limit.
    pub fn truncated(&self) -> bool {
        self.end == Some(EndReason::TimeLimit)
    }
    /// True when the episode is over for either reason.
    pub fn done(&self) -> bool {
        self.end.is_some()
    }
}

/// Errors an env can return. A bad action is rejected, never silently clamped into a score.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum EnvError {
    /// The action has a NaN/inf or a component outside its range.
    #[error("invalid action: {0}")]
    InvalidAction(String),
    /// `step` was called before `reset`, or after the episode ended.
    #[error("step called on an env that needs reset ({0})")]
    NeedsReset(&'static str),
    /// The env could not be set up (e.g. track generation failed for this seed).
    #[error("env setup failed: {0}")]
    Setup(String),
}

/// The shape and bounds of observations and actions.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EnvSpec {
    /// Versioned id, e.g. `CarRacing-dropj-v1`. A behaviour change bumps the version.
    pub id: String,
    /// Observation frame width in pixels.
    pub obs_width: u32,
    /// Observation frame height in pixels.
    pub obs_height: u32,
    /// Step limit after which the episode is truncated.
    pub max_episode_steps: u32,
    /// Simulated seconds per step (1/50 s for the car envs).
    pub dt_secs: f32,
}

/// The contract. `Obs` is usually an RGB frame; `Info` carries per-step flags.
pub trait Env {
    /// Observation type.
    type Obs;
    /// Per-step info type.
    type Info;
    /// Static description of spaces and limits.
    fn spec(&self) -> EnvSpec;
    /// Starts a new episode. `Some(seed)` reseeds; `None` continues the seed stream.
    fn reset(&mut self, seed: Option<u64>) -> Result<(Self::Obs, Self::Info), EnvError>;
    /// Advances one step with `action`.
    fn step(&mut self, action: &CarAction) -> Result<Step<Self::Obs, Self::Info>, EnvError>;
}

/// Validates an action against the car action space: steer ∈ [−1, 1], gas ∈ [0, 1],
/// brake ∈ [0, 1], all finite.
pub fn validate_action(action: &CarAction) -> Result<(), EnvError> {
    let CarAction { steer, gas, brake } = *action;
    let check = |name: &str, v: f32, lo: f32, hi: f32| {
        if !v.is_finite() || v < lo || v > hi {
            Err(EnvError::InvalidAction(format!(
                "{name} = {v} is outside [{lo}, {hi}]"
            )))
        } else {
            Ok(())
        }
    };
    check("steer", steer, -1.0, 1.0)?;
    check("gas", gas, 0.0, 1.0)?;
    check("brake", brake, 0.0, 1.0)?;
    Ok(())
}

/// A conformance checker in the spirit of Gymnasium's `env_checker`: resets with a seed, steps a
/// fixed action sequence twice and demands identical observations and rewards (determinism),
/// checks that `step` rejects a NaN action, and that an episode reports a consistent end.
/// `same` compares observations. Returns a list of problems; empty means conformant.
pub fn check_env<E, F>(env: &mut E, seed: u64, n_steps: usize, same: F) -> Vec<String>
where
    E: Env,
    F: Fn(&E::Obs, &E::Obs) -> bool,
{
    let mut problems = Vec::new();
    let actions: Vec<CarAction> = (0..n_steps)
        .map(|i| CarAction {
            steer: ((i as f32) * 0.37).sin(),
            gas: if i % 7 < 5 { 1.0 } else { 0.0 },
            brake: if i % 11 == 0 { 0.8 } else { 0.0 },
        })
        .collect();
    let run = |env: &mut E| -> Result<(Vec<E::Obs>, Vec<f32>), EnvError> {
        let (obs0, _) = env.reset(Some(seed))?;
        let mut obs = vec![obs0];
        let mut rewards = Vec::new();
        for a in &actions {
            let step = env.step(a)?;
            if step.terminated() && step.truncated() {
                return Err(EnvError::Setup(
                    "a step is both terminated and truncated".into(),
                ));
            }
            rewards.push(step.reward);
            let done = step.done();
            obs.push(step.obs);
            if done {
                break;
            }
        }
        Ok((obs, rewards))
    };
    match (run(env), run(env)) {
        (Ok((o1, r1)), Ok((o2, r2))) => {
            if r1 != r2 {
                problems.push("same seed and actions gave different rewards".to_string());
            }
            if o1.len() != o2.len() || o1.iter().zip(&o2).any(|(a, b)| !same(a, b)) {
                problems.push("same seed and actions gave different observations".to_string());
            }
        }
        (Err(e), _) | (_, Err(e)) => problems.push(format!("rollout failed: {e}")),
    }
    if env.reset(Some(seed)).is_ok() {
        let nan = CarAction {
            steer: f32::NAN,
            gas: 0.0,
            brake: 0.0,
        };
        if env.step(&nan).is_ok() {
            problems.push("a NaN action was accepted; it must be rejected".to_string());
        }
    }
    problems
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nan_and_out_of_range_actions_are_rejected() {
        let ok = CarAction {
            steer: -1.0,
            gas: 1.0,
            brake: 0.8,
        };
        assert!(validate_action(&ok).is_ok());
        for bad in [
            CarAction {
                steer: f32::NAN,
                gas: 0.0,
                brake: 0.0,
            },
            CarAction {
                steer: 1.5,
                gas: 0.0,
                brake: 0.0,
            },
            CarAction {
                steer: 0.0,
                gas: -0.1,
                brake: 0.0,
            },
            CarAction {
                steer: 0.0,
                gas: 0.0,
                brake: f32::INFINITY,
            },
        ] {
            assert!(validate_action(&bad).is_err(), "{bad:?} accepted");
        }
    }

    #[test]
    fn time_limit_is_truncation_not_termination() {
        let s = Step {
            obs: (),
            reward: 0.0,
            end: Some(EndReason::TimeLimit),
            info: (),
        };
        assert!(s.truncated() && !s.terminated());
        let s = Step {
            obs: (),
            reward: -1.0,
            end: Some(EndReason::OutOfPlayfield),
            info: (),
        };
        assert!(s.terminated() && !s.truncated());
    }
}
