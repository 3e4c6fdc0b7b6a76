//! [`Oracle`]: the same planner with the simulator itself as the model and the true rule as
//! the reward, the planner's upper bound.

use std::collections::VecDeque;
use std::time::Instant;

use dropj_protocol::msg::CarAction;

use dropj_mpc_controller::candidates::{CandidateSampler, episode_stream_seed};
use dropj_mpc_controller::policy::{Observation, Policy, PolicyError};

use super::*;

/// How the planner is set up (shared by the oracle and the diagnostics).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanSpec {
    /// The candidates' env.
    pub env: dropj_mpc_controller::candidates::EnvKind,
    /// H.
    pub horizon: usize,
    /// R.
    pub replan_every: usize,
    /// Seed of the candidate stream.
    pub seed: u64,
}

/// MPC with the simulator as the model: at each replan, a snapshot of the shadow, every
/// candidate rolled H steps in the real env and scored by the true rule, the best executed
/// (its first R actions), ties to the first candidate.
pub struct Oracle {
    shadow: SharedShadow,
    roller: Roller,
    sampler: CandidateSampler,
    spec: PlanSpec,
    rule: TrueRule,
    queue: VecDeque<CarAction>,
    t: usize,
    replans: u64,
    tied: u64,
    plan_secs: f64,
}

impl Oracle {
    /// An oracle planning on `shadow` (which a [`ShadowedEnv`] must step).
    pub fn new(shadow: SharedShadow, spec: PlanSpec, rule: TrueRule) -> Result<Oracle, String> {
        let cfg = lock(&shadow).config().clone();
        Ok(Oracle {
            roller: Roller::new(&cfg, false),
            sampler: CandidateSampler::new(spec.env, spec.horizon, spec.seed)?,
            shadow,
            spec,
            rule,
            queue: VecDeque::new(),
            t: 0,
            replans: 0,
            tied: 0,
            plan_secs: 0.0,
        })
    }
}

impl Policy for Oracle {
    fn name(&self) -> String {
        "oracle".into()
    }
    fn reset(&mut self, seed: u64) {
        self.sampler
            .reseed(episode_stream_seed(self.spec.seed, seed));
        self.queue.clear();
        self.t = 0;
        self.replans = 0;
        self.tied = 0;
        self.plan_secs = 0.0;
    }
    fn act(&mut self, _obs: &Observation<'_>) -> Result<CarAction, PolicyError> {
        if self.t.is_multiple_of(self.spec.replan_every) || self.queue.is_empty() {
            let t0 = Instant::now();
            let snap = {
                let s = lock(&self.shadow);
                if !s.in_sync() {
                    self.t += 1;
                    return Err(PolicyError::Failed(
                        "the in-process simulator is not in step with the bus simulator".into(),
                    ));
                }
                s.snapshot()
            }
            .ok_or_else(|| PolicyError::Failed("no episode in the shadow simulator".into()))?;
            let cands = self.sampler.sample();
            let fut = self
                .roller
                .roll(&snap, &cands, &self.rule, false)
                .map_err(|e| PolicyError::Failed(e.to_string()))?;
            let scores: Vec<f64> = fut.iter().map(|f| f.score).collect();
            let best = argmax_first(&scores);
            // No candidate truly better than another: the tie goes to candidate 0.
            self.tied += u64::from(scores.iter().all(|&v| v == scores[0]));
            self.queue.clear();
            self.queue.extend(
                cands.seqs[best]
                    .iter()
                    .take(self.spec.replan_every)
                    .copied(),
            );
            self.replans += 1;
            self.plan_secs += t0.elapsed().as_secs_f64();
        }
        self.t += 1;
        self.queue
            .pop_front()
            .ok_or_else(|| PolicyError::Failed("empty plan".into()))
    }
    fn episode_extras(&self) -> Vec<(String, f64)> {
        vec![
            ("replans".into(), self.replans as f64),
            (
                "plan_ms".into(),
                1e3 * self.plan_secs / self.replans.max(1) as f64,
            ),
            (
                "tied_replans".into(),
                self.tied as f64 / self.replans.max(1) as f64,
            ),
        ]
    }
}
