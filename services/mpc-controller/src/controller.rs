//! The bus-free controller the evaluation and deployment loops call once per env step, the
//! reference's MPC evaluation loop exactly: at env step t the real state is
//! s_t = [μ_VAE(frame_t), c_t, h_t], where (c_t, h_t) = 0 when t % 50 == 0 and otherwise the
//! LSTM state advanced from (c_{t−1}, h_{t−1}) with the real μ_{t−1} and the action executed
//! at t − 1; every R = 4 steps (t % R == 0) the planner replans from s_t with a fresh candidate
//! set and the controller executes the first R actions of the winner.
//!
//! At construction it refuses a reward model whose input size is not z + c + h + 3 of this
//! world model, and one whose manifest records another world model's content hash (unless the
//! caller allows it for an experiment). A refused observation (wrong size, NaN or ±∞ in its
//! μ) returns an error the caller counts; the step still counts, the controller's LSTM state
//! stays as it was, and the next good observation continues from it.

use std::collections::VecDeque;
use std::path::Path;
use std::time::Instant;

use dropj_model_reward::checkpoint::{self as reward_ckpt, Manifest, RewardModel};
use dropj_model_wm::{WorldModel, WorldModelState};
use dropj_protocol::msg::CarAction;

use crate::MpcError;
use crate::candidates::{
    CandidateSampler, EnvKind, H_PREFERENCE, H_SPARSE, REPLAN_EVERY, RESET_EVERY,
    episode_stream_seed,
};
use crate::error::check_finite;
use crate::planner::{CemConfig, Plan, Planner, PlannerConfig, RewardScorer, Scorer};
use dropj_model_wm::hostnet::{HostWorldModel, StepScratch};

/// Mixed into the candidate seed for CEM's sampling stream, so the two streams differ.
const CEM_SEED_MIX: u64 = 0x9e37_79b9_7f4a_7c15;

/// Which planner the controller runs.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub enum PlanMode {
    /// The paper's 15 candidates.
    Paper,
    /// The cross-entropy method over the same horizon (beyond the paper).
    Cem(CemConfig),
}

/// Settings of a [`Controller`]; `Default` is the paper's (CR, R = 4, reset every 50, τ = 0.1).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct ControllerConfig {
    /// Env whose candidate magnitudes to use.
    pub env: EnvKind,
    /// H; `None`: 15 for a preference model, 25 for a sparse one.
    pub horizon: Option<usize>,
    /// R: replan every R steps (1 = plan on every step).
    pub replan_every: usize,
    /// (c, h) reset to zero when the step is a multiple of this.
    pub reset_every: usize,
    /// Mixture-mean temperature of the rollouts.
    pub tau: f32,
    /// Seed of the candidate stream (per controller; [`Controller::reset`] does not rewind it).
    pub seed: u64,
    /// Plan with a reward model recorded against another world model (experiments only).
    pub allow_wm_mismatch: bool,
    /// The planner.
    pub mode: PlanMode,
    /// Beyond the paper: a step's reward is the ensemble mean less this many standard
    /// deviations of its members (0, the paper: the mean; preference models only).
    #[serde(default)]
    pub pessimism: f32,
    /// Beyond the paper: candidates within this much of the best score count as tied, ties to
    /// the first (0, the paper: exact ties only).
    #[serde(default)]
    pub tie_tolerance: f32,
    /// Beyond the paper: the winner must beat the first candidate in every reward member's own
    /// score, else the first candidate is taken (false, the paper: the mean decides).
    #[serde(default)]
    pub tie_agreement: bool,
    /// Beyond the paper: a braking winner must beat the best non-braking candidate by more
    /// than this (0, the paper: no margin).
    #[serde(default)]
    pub brake_margin: f32,
    /// Beyond the paper: at a reset of (c, h), the LSTM is run from zero over the last this
    /// many observed (μ, a) of the episode, so that the reset state already carries the car's
    /// motion (0, the paper: (c, h) = 0).
    #[serde(default)]
    pub warm_start: usize,
}

impl Default for ControllerConfig {
    fn default() -> ControllerConfig {
        ControllerConfig {
            env: EnvKind::Cr,
            horizon: None,
            replan_every: REPLAN_EVERY,
            reset_every: RESET_EVERY,
            tau: 0.1,
            seed: 0,
            allow_wm_mismatch: false,
            mode: PlanMode::Paper,
            pessimism: 0.0,
            tie_tolerance: 0.0,
            tie_agreement: false,
            brake_margin: 0.0,
            warm_start: 0,
        }
    }
}

/// What the construction found out about the reward model's world model.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum WorldModelCheck {
    /// The reward manifest records this world model's hash.
    Verified,
    /// The reward manifest records no world-model hash (a warning is logged).
    Unrecorded,
    /// It records another one, and the mismatch was allowed.
    Overridden {
        /// The recorded hash.
        recorded: String,
    },
}

/// Counters of a controller since construction.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct ControllerStats {
    /// Observations taken (good or refused).
    pub steps: u64,
    /// Observations refused.
    pub refused: u64,
    /// Replans.
    pub replans: u64,
    /// (c, h) resets.
    pub resets: u64,
    /// Seconds spent planning, in total.
    pub plan_secs: f64,
    /// Seconds the last replan took.
    pub last_plan_secs: f64,
}

/// The world-model hash a reward manifest records: an input of role `world-model` (its
/// `sha256` is the world model's content hash), or `train.world_model_hash`.
pub fn recorded_world_model_hash(m: &Manifest) -> Option<String> {
    m.world_model_hash()
}

/// The MPC controller: call [`Controller::step`] once per env step.
pub struct Controller {
    planner: Planner,
    scorer: Box<dyn Scorer + Send>,
    sampler: CandidateSampler,
    cfg: ControllerConfig,
    horizon: usize,
    wm_check: WorldModelCheck,
    t: usize,
    /// (c_t, h_t) of the current step.
    c: Vec<f32>,
    h: Vec<f32>,
    /// (μ_{t−1}, a_{t−1}) of a good previous step.
    prev: Option<(Vec<f32>, CarAction)>,
    /// The last `warm_start` good (μ, a) of the episode, oldest first (unbroken by a refusal).
    history: VecDeque<(Vec<f32>, CarAction)>,
    queue: VecDeque<CarAction>,
    last_plan: Option<Plan>,
    last_state: Option<WorldModelState>,
    stats: ControllerStats,
    scratch: StepScratch,
    cem_seed: u64,
}

impl std::fmt::Debug for Controller {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Controller")
            .field("cfg", &self.cfg)
            .field("horizon", &self.horizon)
            .field("scorer", &self.scorer.name())
            .field("t", &self.t)
            .field("stats", &self.stats)
            .finish_non_exhaustive()
    }
}

impl Controller {
    /// A controller for `wm` (content hash `wm_hash`) and the reward model of
    /// `reward_manifest`; refuses a misfit (see the module doc).
    pub fn new(
        wm: &WorldModel,
        wm_hash: &str,
        reward: RewardModel,
        reward_manifest: &Manifest,
        cfg: ControllerConfig,
    ) -> Result<Controller, MpcError> {
        let net = HostWorldModel::from_burn(wm)?;
        let (d, m) = (net.z_dim(), net.hidden());
        let expected = d + 2 * m + 3;
        if reward.input() != expected {
            return Err(MpcError::InputSize {
                reward: reward.input(),
                expected,
                z: d,
                m,
            });
        }
        let wm_check = match recorded_world_model_hash(reward_manifest) {
            Some(r) if r == wm_hash => WorldModelCheck::Verified,
            Some(r) if cfg.allow_wm_mismatch => {
                tracing::warn!(
                    recorded = %r, actual = %wm_hash,
                    "the reward model was trained on another world model; planning anyway (allowed)"
                );
                WorldModelCheck::Overridden { recorded: r }
            }
            Some(r) => {
                return Err(MpcError::WorldModelHash {
                    recorded: r,
                    actual: wm_hash.into(),
                });
            }
            None => {
                tracing::warn!(
                    world_model = %wm_hash,
                    "the reward manifest records no world-model hash; cannot check that it was trained on this world model"
                );
                WorldModelCheck::Unrecorded
            }
        };
        let horizon = cfg.horizon.unwrap_or(match reward {
            RewardModel::Preference(_) => H_PREFERENCE,
            RewardModel::Sparse(_) => H_SPARSE,
        });
        let scorer = RewardScorer::new(reward).with_pessimism(cfg.pessimism);
        Controller::with_scorer(net, Box::new(scorer), horizon, cfg).map(|mut c| {
            c.wm_check = wm_check;
            c
        })
    }

    /// A controller planning with any scorer (diagnostics: a pixel rule on decoded frames)
    /// over `horizon` steps; no reward-model checks.
    pub fn with_scorer(
        net: HostWorldModel,
        scorer: Box<dyn Scorer + Send>,
        horizon: usize,
        cfg: ControllerConfig,
    ) -> Result<Controller, MpcError> {
        if cfg.replan_every == 0 || cfg.replan_every > horizon {
            return Err(MpcError::Shape(format!(
                "replan every {} steps: must be 1..=H ({horizon})",
                cfg.replan_every
            )));
        }
        if cfg.reset_every == 0 {
            return Err(MpcError::Shape("reset every 0 steps".into()));
        }
        let sampler = CandidateSampler::new(cfg.env, horizon, cfg.seed).map_err(MpcError::Shape)?;
        let m = net.hidden();
        let planner = Planner::new(
            net,
            PlannerConfig {
                tau: cfg.tau,
                tie_tolerance: cfg.tie_tolerance,
                tie_agreement: cfg.tie_agreement,
                brake_margin: cfg.brake_margin,
            },
        );
        Ok(Controller {
            planner,
            scorer,
            sampler,
            horizon,
            wm_check: WorldModelCheck::Unrecorded,
            t: 0,
            c: vec![0.0; m],
            h: vec![0.0; m],
            prev: None,
            history: VecDeque::new(),
            queue: VecDeque::new(),
            last_plan: None,
            last_state: None,
            stats: ControllerStats::default(),
            scratch: StepScratch::default(),
            cem_seed: cfg.seed ^ CEM_SEED_MIX,
            cfg,
        })
    }

    /// Loads both checkpoints (world model on burn's CPU device) and builds the controller.
    pub fn load(
        wm_dir: &Path,
        reward_dir: &Path,
        cfg: ControllerConfig,
    ) -> Result<Controller, MpcError> {
        let device = dropj_model_wm::device(false);
        let (wm, wm_manifest) = dropj_model_wm::checkpoint::load(wm_dir, None, &device)
            .map_err(|e| MpcError::Model(format!("{}: {e}", wm_dir.display())))?;
        let (reward, manifest) = reward_ckpt::load(reward_dir, None)
            .map_err(|e| MpcError::Reward(format!("{}: {e}", reward_dir.display())))?;
        Controller::new(&wm, &wm_manifest.content_hash, reward, &manifest, cfg)
    }

    /// Replaces the scorer (e.g. a pixel rule for a diagnostic run).
    pub fn set_scorer(&mut self, scorer: Box<dyn Scorer + Send>) {
        self.scorer = scorer;
    }

    /// Starts a new episode on the track of `track_seed`: [`Controller::reset`], and the
    /// candidate stream (and CEM's) restarted from [`episode_stream_seed`] of the policy seed
    /// and the track's, so that the episode's plans are the same whichever episodes ran before.
    pub fn reset_episode(&mut self, track_seed: u64) {
        self.reset();
        let seed = episode_stream_seed(self.cfg.seed, track_seed);
        self.sampler.reseed(seed);
        self.cem_seed = seed ^ CEM_SEED_MIX;
    }

    /// Starts a new episode: step 0, (c, h) = 0, no queued actions. The candidate stream goes
    /// on from where it was; [`Controller::reset_episode`] restarts it for a track.
    pub fn reset(&mut self) {
        self.t = 0;
        self.c.fill(0.0);
        self.h.fill(0.0);
        self.prev = None;
        self.history.clear();
        self.queue.clear();
    }

    /// One env step from an 84×84 RGB preprocessed observation (rgb8, HWC): the action to
    /// execute now.
    ///
    /// The step runs on a worker of the current rayon pool (`rayon::scope` moves a call from
    /// outside the pool onto one, and runs a call from inside it in place): called from
    /// another thread, that thread and the pool's were three threads on two cores, and the
    /// workers waiting between the step's parallel parts slowed its serial parts.
    pub fn step(&mut self, frame: &[u8]) -> Result<CarAction, MpcError> {
        rayon::scope(|_| match self.planner.net().encode_mu(frame) {
            Ok(mu) => self.step_mu_here(&mu),
            Err(e) => {
                self.refuse();
                Err(e.into())
            }
        })
    }

    fn refuse(&mut self) {
        self.stats.steps += 1;
        self.stats.refused += 1;
        self.t += 1;
        self.prev = None;
        self.history.clear();
    }

    /// (c, h) ← the LSTM's step from (z, a) (the next z is not needed here).
    fn advance(&mut self, z0: &[f32], a0: &CarAction) {
        self.planner.net().advance_row(
            z0,
            [a0.steer, a0.gas, a0.brake],
            &mut self.c,
            &mut self.h,
            &mut self.scratch,
        );
    }

    /// One env step from the observation's μ (on a worker of the current rayon pool, as
    /// [`Controller::step`]).
    pub fn step_mu(&mut self, mu: &[f32]) -> Result<CarAction, MpcError> {
        rayon::scope(|_| self.step_mu_here(mu))
    }

    fn step_mu_here(&mut self, mu: &[f32]) -> Result<CarAction, MpcError> {
        let d = self.planner.net().z_dim();
        if mu.len() != d {
            self.refuse();
            return Err(MpcError::Shape(format!(
                "observation μ has {} values, the world model's z has {d}",
                mu.len()
            )));
        }
        if let Err(e) = check_finite("observation μ", mu) {
            self.refuse();
            return Err(e);
        }
        if self.t.is_multiple_of(self.cfg.reset_every) {
            self.c.fill(0.0);
            self.h.fill(0.0);
            self.stats.resets += 1;
            self.prev = None;
            // Warm start (beyond the paper): replay the recent past from the zero state.
            let history = std::mem::take(&mut self.history);
            for (z0, a0) in &history {
                self.advance(z0, a0);
            }
            self.history = history;
        } else if let Some((z0, a0)) = self.prev.take() {
            self.advance(&z0, &a0);
        }
        let state = WorldModelState {
            z: mu.to_vec(),
            c: self.c.clone(),
            h: self.h.clone(),
        };
        if self.t.is_multiple_of(self.cfg.replan_every) || self.queue.is_empty() {
            let started = Instant::now();
            let plan = match self.cfg.mode {
                PlanMode::Paper => {
                    let cands = self.sampler.sample();
                    self.planner.plan(&state, &cands, self.scorer.as_ref())
                }
                PlanMode::Cem(cem) => {
                    self.cem_seed = self.cem_seed.wrapping_add(1);
                    self.planner.plan_cem(
                        &state,
                        self.horizon,
                        &cem,
                        self.cem_seed,
                        self.scorer.as_ref(),
                    )
                }
            };
            let plan = match plan {
                Ok(p) => p,
                Err(e) => {
                    self.refuse();
                    return Err(e);
                }
            };
            let secs = started.elapsed().as_secs_f64();
            self.stats.replans += 1;
            self.stats.plan_secs += secs;
            self.stats.last_plan_secs = secs;
            self.queue.clear();
            self.queue
                .extend(plan.actions.iter().take(self.cfg.replan_every).cloned());
            self.last_plan = Some(plan);
        }
        let a = self
            .queue
            .pop_front()
            .ok_or_else(|| MpcError::Shape("the plan has no actions".into()))?;
        self.prev = Some((mu.to_vec(), a));
        if self.cfg.warm_start > 0 {
            if self.history.len() == self.cfg.warm_start {
                self.history.pop_front();
            }
            self.history.push_back((mu.to_vec(), a));
        }
        self.last_state = Some(state);
        self.t += 1;
        self.stats.steps += 1;
        Ok(a)
    }

    /// Tells the controller that the env executed `a` instead of the action the last step
    /// returned (a watchdog's safe action), so (c, h) advance with what really happened.
    pub fn executed(&mut self, a: CarAction) {
        if let Some((_, last)) = self.prev.as_mut() {
            *last = a;
        }
    }

    /// The last replan (the winner's latents z_0 … z_H and every candidate's score).
    pub fn last_plan(&self) -> Option<&Plan> {
        self.last_plan.as_ref()
    }

    /// The real state s_t of the last good step.
    pub fn state(&self) -> Option<&WorldModelState> {
        self.last_state.as_ref()
    }

    /// The step counter within the episode (the next step's t).
    pub fn t(&self) -> usize {
        self.t
    }

    /// H.
    pub fn horizon(&self) -> usize {
        self.horizon
    }

    /// Counters.
    pub fn stats(&self) -> &ControllerStats {
        &self.stats
    }

    /// What the reward model's world-model hash check found.
    pub fn world_model_check(&self) -> &WorldModelCheck {
        &self.wm_check
    }

    /// The host world model (its `encode_mu` is the controller's).
    pub fn net(&self) -> &HostWorldModel {
        self.planner.net()
    }

    /// The settings.
    pub fn config(&self) -> &ControllerConfig {
        &self.cfg
    }
}
