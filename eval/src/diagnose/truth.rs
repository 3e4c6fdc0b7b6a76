//! The truth a candidate is measured against: the simulator's config, the true reward rule,
//! and [`Roller`], which rolls a candidate H steps from a snapshot of the real env.

use dropj_env::Env;
use dropj_simulator::{CarEnv, SimConfig, Snapshot};

use crate::runner::EvalError;
use dropj_mpc_controller::candidates::CandidateSet;

/// The simulator config of `dropj-simulator serve --env <env>` without a config file (what
/// `dropj eval` starts): the env's defaults.
pub fn sim_config(env: &str) -> Result<SimConfig, EvalError> {
    let kind = dropj_simulator::EnvKind::parse(env)
        .ok_or_else(|| EvalError::Env(format!("unknown env `{env}` (cr, ocr-chuck, ocr-cars)")))?;
    Ok(SimConfig::for_kind(kind))
}

pub(crate) fn env_err(e: impl std::fmt::Display) -> EvalError {
    EvalError::Env(format!("in-process simulator: {e}"))
}

/// The true reward rule a candidate is scored by.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrueRule {
    /// Subtracted per off-road step (grass, kerb or out of the playfield: the `crash` flag the
    /// grass rate counts), on top of the simulator's own −1 (0: the simulator's reward alone).
    pub grass_penalty: f64,
}

impl Default for TrueRule {
    fn default() -> TrueRule {
        TrueRule { grass_penalty: 0.0 }
    }
}

/// One candidate's true H-step future.
#[derive(Debug, Clone, PartialEq)]
pub struct TrueFuture {
    /// Σ of the rule over the H steps: step reward − penalty·crash; when the episode is
    /// terminated inside the horizon (out of the playfield), each step left counts as an
    /// off-road step, so leaving the playfield never beats staying on the grass; after a time
    /// limit, 0.
    pub score: f64,
    /// Σ of the simulator's step rewards over the steps taken.
    pub reward: f64,
    /// Off-road steps among them.
    pub crash_steps: u32,
    /// Steps taken (< H when the episode ended inside the horizon).
    pub steps: u32,
    /// The observations after actions 1 … H − 1 (only when the roller renders and was asked).
    pub frames: Vec<Vec<u8>>,
}

/// Rolls candidates from a snapshot in its own env and scores them by a [`TrueRule`].
pub struct Roller {
    env: CarEnv,
    off_road_reward: f64,
}

impl Roller {
    /// A roller for envs of `cfg`; `render` off is physics only (the oracle needs no frames).
    pub fn new(cfg: &SimConfig, render: bool) -> Roller {
        let mut cfg = cfg.clone();
        cfg.render_obs = render;
        Roller {
            off_road_reward: f64::from(cfg.off_road_reward),
            env: CarEnv::new(cfg),
        }
    }

    /// Each candidate of `cands` rolled H steps from `snap` (restored before each), in order.
    pub fn roll(
        &mut self,
        snap: &Snapshot,
        cands: &CandidateSet,
        rule: &TrueRule,
        keep_frames: bool,
    ) -> Result<Vec<TrueFuture>, EvalError> {
        let keep = keep_frames && self.env.config().render_obs;
        cands
            .seqs
            .iter()
            .map(|seq| {
                self.env.restore(snap);
                let mut f = TrueFuture {
                    score: 0.0,
                    reward: 0.0,
                    crash_steps: 0,
                    steps: 0,
                    frames: Vec::new(),
                };
                for (t, a) in seq.iter().enumerate() {
                    let s = self.env.step(a).map_err(env_err)?;
                    let crash = s.info.crash;
                    f.reward += f64::from(s.reward);
                    f.crash_steps += u32::from(crash);
                    f.steps += 1;
                    f.score += f64::from(s.reward) - if crash { rule.grass_penalty } else { 0.0 };
                    if keep && t + 1 < seq.len() && s.end.is_none() {
                        f.frames.push(s.obs.data);
                    }
                    if let Some(end) = s.end {
                        if end.is_terminal() {
                            let left = (seq.len() - t - 1) as f64;
                            f.score += left * (self.off_road_reward - rule.grass_penalty);
                        }
                        break;
                    }
                }
                Ok(f)
            })
            .collect()
    }
}

/// The index of the highest value, ties to the first (the planner's rule).
pub fn argmax_first(xs: &[f64]) -> usize {
    let mut best = 0;
    for (i, &x) in xs.iter().enumerate() {
        if x > xs[best] {
            best = i;
        }
    }
    best
}
