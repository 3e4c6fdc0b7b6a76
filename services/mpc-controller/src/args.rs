//! The flags every command that drives a learned policy shares (`dropj mpc run`, `dropj eval`):
//! the models, the planner's settings, and the policy they make. One definition, so the
//! deployed controller and the evaluation take the same flags with the same checks.

use std::path::PathBuf;

use clap::Args;

use crate::policy::{Constant, Mpc, Policy, PolicyError, UniformRandom};

/// The policy flags: the world model and reward checkpoints, and the planner's settings.
#[derive(Args, Debug, Clone)]
pub struct ModelArgs {
    /// World-model checkpoint directory (needed by the `mpc` method).
    #[arg(long)]
    pub wm: Option<PathBuf>,
    /// Reward-model checkpoint directory (needed by the `mpc` method).
    #[arg(long)]
    pub reward: Option<PathBuf>,
    /// Accept a reward model trained on another world model (its manifest names another
    /// content hash). For experiments only.
    #[arg(long)]
    pub allow_wm_mismatch: bool,
    /// Seed of the planner's candidate sampling and of the random policy. Each episode's
    /// stream derives from it and the track's seed, so a track is driven the same whichever
    /// tracks run with it (`--seeds 1` and `--seeds 0..4` give track 1 the same episode).
    #[arg(long, default_value_t = 0)]
    pub policy_seed: u64,
    /// Replan every R steps (the paper: 4; 1 plans on every step, an option beyond the paper).
    #[arg(long, default_value_t = 4)]
    pub replan_every: usize,
    /// Planning horizon H (default: 15 for a preference model, 25 for a sparse one).
    #[arg(long)]
    pub horizon: Option<usize>,
    /// The planner: `paper` (the 15 candidates of the reference) or `cem` (the cross-entropy
    /// method over the same horizon, an option beyond the paper).
    #[arg(long, default_value = "paper")]
    pub planner: String,
    /// Ensemble pessimism κ (beyond the paper): each step scores the reward ensemble's mean
    /// less κ times its members' standard deviation, so that states the labels never covered
    /// score lower; 0 is the paper's mean.
    #[arg(long, default_value_t = 0.0)]
    pub pessimism: f32,
    /// Tie tolerance ε (beyond the paper): a candidate whose score is within ε of the best counts
    /// as tied, and ties go to the first candidate, the constant [0, 0.2, 0] (the paper: exact
    /// ties only, 0). With labels that rank safety and not speed, the learned reward's small
    /// differences between safe futures are noise; ε lets the planner keep the full-gas straight
    /// unless the reward sees it as clearly worse. In units of the summed reward.
    #[arg(long, default_value_t = 0.0)]
    pub tie_tolerance: f32,
    /// Agreement tie rule (beyond the paper): the winner must also beat the first candidate, the
    /// constant [0, 0.2, 0], in each reward member's own summed score; where one member scores
    /// the first candidate at least as high, the members disagree that leaving it is better,
    /// and the first candidate is taken. Unlike --tie-tolerance it needs no unit: members whose
    /// seeds put their rewards on different scales still agree or not. Preference ensembles
    /// only (a sparse classifier has no members). Measured on one demo's labels it drove
    /// faster and left the road more, like a larger --tie-tolerance (docs/notebook/mpc-controller.md).
    #[arg(long)]
    pub tie_agreement: bool,
    /// Brake margin (beyond the paper): a winner whose first action brakes must beat the best
    /// candidate whose first action does not by more than this, else that one is taken. D's
    /// synthetic player never brakes, so what a reward learnt from it makes of the slower
    /// states a brake leads to is extrapolation, and a safety-only reward tends to like them:
    /// the car crawls. In units of the summed reward, like --tie-tolerance; 0 (the paper): no
    /// margin. Measured on four demo world models with three reward seeds each, 0.1 met issue
    /// 14's bar over 20 tracks in 8 cases of 12 (0: 6, 0.2: 3), but on a fifth world model
    /// it left the road on 25 % of the steps, against 5.9 % without (docs/notebook/mpc-controller.md).
    #[arg(long, default_value_t = 0.0)]
    pub brake_margin: f32,
    /// Reset the world model's (c, h) every this many steps (the paper: 50). The MDN-RNN was
    /// trained on sequences that start from the zero state; a reset keeps it near them.
    #[arg(long, default_value_t = crate::candidates::RESET_EVERY)]
    pub reset_every: usize,
    /// Warm start W (beyond the paper): at a reset, run the LSTM from zero over the last W
    /// observed (μ, a) of the episode instead of planning from the zero state, which knows
    /// nothing of the car's speed (the frames alone do not show it). 0 is the paper's reset.
    #[arg(long, default_value_t = 0)]
    pub warm_start: usize,
}

impl ModelArgs {
    /// The planner settings these flags ask for.
    pub fn planner(&self) -> Result<crate::policy::PlannerOptions, String> {
        let cem = match self.planner.as_str() {
            "paper" => false,
            "cem" => true,
            p => return Err(format!("--planner {p}: paper or cem")),
        };
        if self.replan_every == 0 {
            return Err("--replan-every 0: at least 1".into());
        }
        if self.horizon == Some(0) {
            return Err("--horizon 0: at least 1".into());
        }
        if !(self.pessimism.is_finite() && self.pessimism >= 0.0) {
            return Err(format!(
                "--pessimism {}: a number of standard deviations, 0 or more",
                self.pessimism
            ));
        }
        if !(self.tie_tolerance.is_finite() && self.tie_tolerance >= 0.0) {
            return Err(format!(
                "--tie-tolerance {}: a score difference, 0 or more",
                self.tie_tolerance
            ));
        }
        if !(self.brake_margin.is_finite() && self.brake_margin >= 0.0) {
            return Err(format!(
                "--brake-margin {}: a score difference, 0 or more",
                self.brake_margin
            ));
        }
        if self.reset_every == 0 {
            return Err("--reset-every 0: at least 1".into());
        }
        Ok(crate::policy::PlannerOptions {
            seed: self.policy_seed,
            allow_wm_mismatch: self.allow_wm_mismatch,
            replan_every: self.replan_every,
            horizon: self.horizon,
            cem,
            pessimism: self.pessimism,
            tie_tolerance: self.tie_tolerance,
            tie_agreement: self.tie_agreement,
            brake_margin: self.brake_margin,
            reset_every: self.reset_every,
            warm_start: self.warm_start,
        })
    }
}

impl ModelArgs {
    /// What is wrong with these flags; `needed`: the method needs both models.
    pub fn problems(&self, needed: bool) -> Vec<String> {
        let mut p = Vec::new();
        if let Err(e) = self.planner() {
            p.push(e);
        }
        match (&self.wm, &self.reward) {
            (Some(wm), Some(rw)) => {
                if let Err(e) = dropj_model_wm::checkpoint::read_manifest(wm) {
                    p.push(format!(
                        "--wm {}: not a readable world-model checkpoint: {e}",
                        wm.display()
                    ));
                }
                if let Err(e) = dropj_model_reward::checkpoint::read_manifest(rw) {
                    p.push(format!(
                        "--reward {}: not a readable reward checkpoint: {e}",
                        rw.display()
                    ));
                }
            }
            _ if needed => p.push("the mpc method needs --wm and --reward".into()),
            _ => {}
        }
        p
    }
}

/// The problem with `--env`, if any.
pub fn env_ok(env: &str) -> Option<String> {
    (!["cr", "ocr-chuck", "ocr-cars"].contains(&env))
        .then(|| format!("--env {env}: one of cr, ocr-chuck, ocr-cars"))
}

/// A deployable policy by name: `mpc` (loads the models and checks that they belong
/// together; `decoder` also loads the VAE's decoder, for the dream a viewer shows), `constant`
/// (the paper's [0, 0.2, 0]) or `random` (uniform, seeded by `--policy-seed`).
pub fn make_policy(
    name: &str,
    m: &ModelArgs,
    env: &str,
    decoder: bool,
) -> Result<Box<dyn Policy + Send>, PolicyError> {
    Ok(match name {
        "constant" => Box::new(Constant),
        "random" => Box::new(UniformRandom::new(m.policy_seed)),
        "mpc" => {
            let (Some(wm), Some(rw)) = (&m.wm, &m.reward) else {
                return Err(PolicyError::Setup(
                    "the mpc method needs --wm and --reward".into(),
                ));
            };
            let opts = m.planner().map_err(PolicyError::Setup)?;
            let mpc = Mpc::load(wm, rw, env, &opts)?;
            Box::new(if decoder { mpc.with_decoder(wm)? } else { mpc })
        }
        other => {
            return Err(PolicyError::Setup(format!(
                "--method {other}: one of mpc, constant, random"
            )));
        }
    })
}
