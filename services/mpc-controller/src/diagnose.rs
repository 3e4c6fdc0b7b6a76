//! `dropj eval --diagnose`: why a policy fails, separated into planner, world model and reward.
//!
//! The simulator's snapshot/restore makes the true future of any candidate computable. An
//! in-process copy of the simulator ([`Shadow`], the library's `CarEnv` with the same seeded
//! track and config as the bus simulator) is stepped beside the bus simulator with every
//! executed action ([`ShadowedEnv`]); each step's reward, off-road flag and observation bytes
//! are compared, so the rows of the table still come from the bus simulator and the shadow is
//! checked to be that simulator (a mismatch is counted, logged and reported). From the shadow's
//! snapshot at a replan, [`Roller`] rolls each candidate H steps in a second env and scores it
//! by the [`TrueRule`] (the simulator's own per-step reward, the one `eval` reports as return,
//! minus an optional penalty per off-road step, the flag eval's grass rate counts).
//!
//! - [`Oracle`]: the same planner (the 15 candidates of `candidates.rs`, H, replan every R,
//!   ties to the first) with the simulator itself as the model and the true rule as the
//!   reward: the planner's upper bound, an extra method row `oracle` in the table.
//! - [`DiagnosedMpc`]: the learned MPC unchanged (its controller and planner are the paper's),
//!   and at every k-th replan the candidates' true scores from snapshot rollouts against the
//!   dream scores (`Plan::scores`): Spearman ρ, whether the dream's pick is the true best or in
//!   the true top 3, and the true score it gives up (regret). On the same rollouts, the learned
//!   reward r̂ of the *real* states (each real frame encoded to μ by the world model's VAE,
//!   (c, h) advanced along the real μ and actions from the controller's (c, h) at the replan, as
//!   the controller advances them, with no reset inside the horizon, as in the dream) is
//!   summed per candidate: ρ(r̂ on real, true) is the reward's fidelity, ρ(dream, r̂ on real)
//!   the world model's (same reward, dreamt against real states). The dream's *pace*: each
//!   candidate's open-loop dream from the real state against its true μ, the true step nearest
//!   the dream's last latent as a share of the steps dreamt (1: the dream keeps up).
//!
//! The candidate sets the controller drew are reproduced by a second sampler with the
//! controller's seed, env and horizon, drawn once per replan as the controller draws; each
//! diagnosed replan checks that the controller's winner is that set's candidate.

use std::collections::VecDeque;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use dropj_env::Env;
use dropj_protocol::msg::CarAction;
use dropj_reward_trainer::checkpoint as reward_ckpt;
use dropj_simulator::{CarEnv, SimConfig, Snapshot};
use rayon::prelude::*;

use crate::candidates::{CandidateSampler, CandidateSet, episode_stream_seed};
use crate::eval::{EnvClient, EpisodeResult, EvalError, ResetOut, StepOut};
use crate::hostnet::StepScratch;
use crate::planner::{RewardScorer, Scorer};
use crate::policy::{Mpc, Observation, Policy, PolicyError};

/// Default k of `--diagnose-every`: every 2nd replan (≈ 125 diagnosed replans per 1000-step
/// episode).
pub const DEFAULT_EVERY: usize = 2;

/// The simulator config of `dropj-simulator serve --env <env>` without a config file (what
/// `dropj eval` starts): the env's defaults.
pub fn sim_config(env: &str) -> Result<SimConfig, EvalError> {
    let kind = dropj_simulator::EnvKind::parse(env)
        .ok_or_else(|| EvalError::Env(format!("unknown env `{env}` (cr, ocr-chuck, ocr-cars)")))?;
    Ok(SimConfig::for_kind(kind))
}

fn env_err(e: impl std::fmt::Display) -> EvalError {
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

/// The in-process copy of the episode's simulator, stepped beside the bus simulator.
pub struct Shadow {
    env: CarEnv,
    frame: Vec<u8>,
    live: bool,
    in_sync: bool,
    /// Steps (and resets) compared with the bus simulator, in total.
    pub compared: u64,
    /// Of them, those whose reward, off-road flag, end or observation differed.
    pub mismatches: u64,
}

/// A [`Shadow`] shared by the env wrapper and the policy that reads it.
pub type SharedShadow = Arc<Mutex<Shadow>>;

fn lock(s: &SharedShadow) -> std::sync::MutexGuard<'_, Shadow> {
    s.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Shadow {
    /// A shadow simulator of `cfg` (the same as the bus simulator's).
    pub fn new(cfg: SimConfig) -> Shadow {
        Shadow {
            env: CarEnv::new(cfg),
            frame: Vec::new(),
            live: false,
            in_sync: false,
            compared: 0,
            mismatches: 0,
        }
    }

    /// Shared.
    pub fn shared(cfg: SimConfig) -> SharedShadow {
        Arc::new(Mutex::new(Shadow::new(cfg)))
    }

    /// The config.
    pub fn config(&self) -> &SimConfig {
        self.env.config()
    }

    /// The current observation (rgb8).
    pub fn frame(&self) -> &[u8] {
        &self.frame
    }

    /// A snapshot of the current state (`None` before the first reset).
    pub fn snapshot(&self) -> Option<Snapshot> {
        self.env.snapshot()
    }

    /// True while every step of this episode matched the bus simulator.
    pub fn in_sync(&self) -> bool {
        self.live && self.in_sync
    }

    fn mismatch(&mut self, what: &str) {
        self.mismatches += 1;
        if self.in_sync {
            tracing::warn!(
                "the in-process simulator differs from the bus simulator ({what}); the diagnostics of this episode stop (is the bus simulator started with another config?)"
            );
        }
        self.in_sync = false;
    }

    fn reset(&mut self, seed: u64, bus_obs: &[u8]) -> Result<(), EvalError> {
        let (frame, _) = self.env.reset(Some(seed)).map_err(env_err)?;
        self.frame = frame.data;
        self.live = true;
        self.in_sync = true;
        self.compared += 1;
        if self.frame != bus_obs {
            self.mismatch("reset observation");
        }
        Ok(())
    }

    fn step(&mut self, a: &CarAction, bus: &StepOut) {
        if !self.live {
            return;
        }
        self.compared += 1;
        match self.env.step(a) {
            Ok(s) => {
                let done = s.end.is_some();
                self.frame = s.obs.data;
                if s.reward != bus.reward || s.info.crash != bus.crash || done != bus.done {
                    self.mismatch("reward, off-road flag or end");
                } else if self.frame != bus.obs.data {
                    self.mismatch("observation");
                }
                if done {
                    self.live = false;
                }
            }
            Err(e) => {
                self.mismatch(&e.to_string());
                self.live = false;
            }
        }
    }
}

/// An [`EnvClient`] that steps a [`Shadow`] beside the real one and compares them.
pub struct ShadowedEnv<'a> {
    inner: &'a mut dyn EnvClient,
    shadow: SharedShadow,
}

impl<'a> ShadowedEnv<'a> {
    /// `inner` with `shadow` beside it.
    pub fn new(inner: &'a mut dyn EnvClient, shadow: SharedShadow) -> ShadowedEnv<'a> {
        ShadowedEnv { inner, shadow }
    }
}

impl EnvClient for ShadowedEnv<'_> {
    fn reset(&mut self, seed: u64) -> Result<ResetOut, EvalError> {
        let r = self.inner.reset(seed)?;
        lock(&self.shadow).reset(seed, &r.obs.data)?;
        Ok(r)
    }
    fn step(&mut self, action: &CarAction) -> Result<StepOut, EvalError> {
        let s = self.inner.step(action)?;
        lock(&self.shadow).step(action, &s);
        Ok(s)
    }
}

/// How the planner is set up (shared by the oracle and the diagnostics).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlanSpec {
    /// The candidates' env.
    pub env: crate::candidates::EnvKind,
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

/// The figures of one diagnosed replan.
#[derive(Debug, Clone, PartialEq)]
pub struct ReplanDiagnosis {
    /// Env step of the replan.
    pub step: u32,
    /// The dream's pick.
    pub best: usize,
    /// Dream scores (`Plan::scores`).
    pub dream: Vec<f64>,
    /// True scores from the snapshot rollouts.
    pub truth: Vec<f64>,
    /// Σ r̂ of the real rollouts' states.
    pub rhat: Vec<f64>,
    /// ρ(dream, true); `None` when one side is constant.
    pub rho_plan: Option<f64>,
    /// ρ(r̂ on real states, true).
    pub rho_reward: Option<f64>,
    /// ρ(dream, r̂ on real states).
    pub rho_model: Option<f64>,
    /// The true scores differ (not all equal): only such a replan can be decided right or wrong.
    pub decisive: bool,
    /// The pick's true score is the highest.
    pub true_best: bool,
    /// Fewer than 3 candidates score truly higher than the pick.
    pub true_top3: bool,
    /// Highest true score − the pick's.
    pub regret: f64,
    /// How far the dream keeps up with the true future, mean over the candidates: the true
    /// step k whose μ lies nearest the dream's last latent over n steps, as k / n (1: keeps
    /// pace; less: the dream lags, so what lies ahead arrives late in it). `None` when no
    /// candidate's true future has two frames.
    pub pace: Option<f64>,
    /// Each candidate's pace, in candidate order (NaN where undefined).
    pub paces: Vec<f64>,
}

fn rho(a: &[f64], b: &[f64]) -> Option<f64> {
    dropj_stats::spearman(a, b).ok().map(|s| s.rho)
}

impl ReplanDiagnosis {
    /// The figures of a replan from its three score vectors and the dream's pick.
    pub fn new(
        step: u32,
        best: usize,
        dream: Vec<f64>,
        truth: Vec<f64>,
        rhat: Vec<f64>,
    ) -> ReplanDiagnosis {
        let top = truth.iter().copied().fold(f64::NEG_INFINITY, f64::max);
        let pick = truth[best];
        let higher = truth.iter().filter(|&&v| v > pick).count();
        ReplanDiagnosis {
            step,
            best,
            rho_plan: rho(&dream, &truth),
            rho_reward: rho(&rhat, &truth),
            rho_model: rho(&dream, &rhat),
            decisive: truth.iter().any(|&v| v != truth[0]),
            true_best: higher == 0,
            true_top3: higher < 3,
            regret: top - pick,
            pace: None,
            paces: Vec::new(),
            dream,
            truth,
            rhat,
        }
    }
}

/// How far one open-loop dream keeps up with its true future: `dream[j]` is the latent
/// predicted after j + 1 actions, `truth[k]` the true μ after k (truth\[0\] the start); k / n
/// for the true step k nearest the last of the n = min(dream, truth − 1) dream latents
/// (`None` when n = 0).
pub fn dream_pace(dream: &[&[f32]], truth: &[&[f32]], d: usize) -> Option<f64> {
    let n = dream.len().min(truth.len().saturating_sub(1));
    if n == 0 || d == 0 {
        return None;
    }
    let real: Vec<f32> = truth[..=n].iter().flat_map(|z| z.iter().copied()).collect();
    let k = dropj_world_model::eval::matched_steps(dream[n - 1], &real, d);
    k.first().map(|&k| k as f64 / n as f64)
}

/// One MPC episode's diagnostics.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EpisodeDiagnosis {
    /// Track seed.
    pub seed: u64,
    /// Replans of the episode.
    pub replans: u64,
    /// The diagnosed ones.
    pub records: Vec<ReplanDiagnosis>,
    /// Replans skipped because the shadow was out of step with the bus simulator.
    pub skipped: u64,
    /// Seconds spent on the diagnostics.
    pub secs: f64,
}

/// Per-episode means of [`EpisodeDiagnosis`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct EpisodeSummary {
    /// Diagnosed replans.
    pub diagnosed: usize,
    /// Mean ρ(dream, true) over the replans where it is defined (NaN: none).
    pub rho_plan: f64,
    /// Replans where ρ(dream, true) is undefined (all true scores or all dream scores equal).
    pub undefined: usize,
    /// Diagnosed replans whose true scores differ.
    pub decisive: usize,
    /// Share of the decisive replans whose pick is the true best.
    pub true_best: f64,
    /// Share of them whose pick is in the true top 3.
    pub true_top3: f64,
    /// Mean regret (true score) over the decisive replans.
    pub regret: f64,
    /// Mean ρ(r̂ on real, true).
    pub rho_reward: f64,
    /// Mean ρ(dream, r̂ on real).
    pub rho_model: f64,
    /// Mean pace of the dreams ([`ReplanDiagnosis::pace`]).
    pub pace: f64,
}

fn mean_defined(xs: impl Iterator<Item = Option<f64>>) -> f64 {
    let v: Vec<f64> = xs.flatten().collect();
    if v.is_empty() {
        f64::NAN
    } else {
        v.iter().sum::<f64>() / v.len() as f64
    }
}

impl EpisodeDiagnosis {
    /// The episode's means.
    pub fn summary(&self) -> EpisodeSummary {
        let r = &self.records;
        let dec: Vec<&ReplanDiagnosis> = r.iter().filter(|x| x.decisive).collect();
        let n = dec.len() as f64;
        let share = |f: fn(&ReplanDiagnosis) -> bool| {
            if dec.is_empty() {
                f64::NAN
            } else {
                dec.iter().filter(|x| f(x)).count() as f64 / n
            }
        };
        EpisodeSummary {
            diagnosed: r.len(),
            rho_plan: mean_defined(r.iter().map(|x| x.rho_plan)),
            undefined: r.iter().filter(|x| x.rho_plan.is_none()).count(),
            decisive: dec.len(),
            true_best: share(|x| x.true_best),
            true_top3: share(|x| x.true_top3),
            regret: if dec.is_empty() {
                f64::NAN
            } else {
                dec.iter().map(|x| x.regret).sum::<f64>() / n
            },
            rho_reward: mean_defined(r.iter().map(|x| x.rho_reward)),
            rho_model: mean_defined(r.iter().map(|x| x.rho_model)),
            pace: mean_defined(r.iter().map(|x| x.pace)),
        }
    }
}

/// Where the diagnosed MPC leaves its figures (one entry per episode, appended at reset).
pub type DiagnosisSink = Arc<Mutex<Vec<EpisodeDiagnosis>>>;

/// The learned MPC, diagnosed at every k-th replan (see the module doc).
pub struct DiagnosedMpc {
    mpc: Mpc,
    reward: RewardScorer,
    shadow: SharedShadow,
    roller: Roller,
    sampler: CandidateSampler,
    every: usize,
    rule: TrueRule,
    sink: DiagnosisSink,
    replans: u64,
    t: u32,
}

impl DiagnosedMpc {
    /// Wraps `mpc` (paper planner) with the reward model of `reward_dir` for r̂ of real states.
    pub fn new(
        mpc: Mpc,
        reward_dir: &Path,
        shadow: SharedShadow,
        every: usize,
        rule: TrueRule,
        sink: DiagnosisSink,
    ) -> Result<DiagnosedMpc, PolicyError> {
        let ctl = mpc.controller();
        if ctl.config().mode != crate::controller::PlanMode::Paper {
            return Err(PolicyError::Failed(
                "--diagnose needs the paper planner (--planner paper)".into(),
            ));
        }
        let (model, _) = reward_ckpt::load(reward_dir, None)
            .map_err(|e| PolicyError::Failed(format!("{}: {e}", reward_dir.display())))?;
        let sampler = CandidateSampler::new(ctl.config().env, ctl.horizon(), ctl.config().seed)
            .map_err(PolicyError::Failed)?;
        let cfg = lock(&shadow).config().clone();
        Ok(DiagnosedMpc {
            // Scored as the controller scores (its pessimism too), so that ρ model compares
            // like with like.
            reward: RewardScorer::new(model).with_pessimism(ctl.config().pessimism),
            roller: Roller::new(&cfg, true),
            sampler,
            shadow,
            every: every.max(1),
            rule,
            sink,
            replans: 0,
            t: 0,
            mpc,
        })
    }

    /// The planner's setup (for an oracle on the same candidates).
    pub fn spec(&self) -> PlanSpec {
        plan_spec(&self.mpc)
    }

    fn diagnose(
        &mut self,
        snap: &Snapshot,
        frame0: &[u8],
        cands: &CandidateSet,
    ) -> Result<ReplanDiagnosis, PolicyError> {
        let fail = |e: String| PolicyError::Failed(format!("diagnostics: {e}"));
        let ctl = self.mpc.controller();
        let plan = ctl.last_plan().ok_or_else(|| fail("no plan".into()))?;
        let state = ctl.state().ok_or_else(|| fail("no state".into()))?;
        if plan.scores.len() != cands.len() || cands.seqs[plan.best] != plan.actions {
            return Err(fail(
                "the reproduced candidate set is not the controller's (sampler out of step)".into(),
            ));
        }
        let fut = self
            .roller
            .roll(snap, cands, &self.rule, true)
            .map_err(|e| fail(e.to_string()))?;
        let net = ctl.net();
        let (d, m) = (net.z_dim(), net.hidden());
        // μ of every real frame, both cores.
        let frames: Vec<(usize, usize, &[u8])> = fut
            .iter()
            .enumerate()
            .flat_map(|(i, f)| {
                f.frames
                    .iter()
                    .enumerate()
                    .map(move |(t, x)| (i, t + 1, x.as_slice()))
            })
            .collect();
        let mus: Vec<Vec<f32>> = frames
            .par_iter()
            .map(|(_, _, x)| net.encode_mu(x))
            .collect::<Result<_, _>>()
            .map_err(|e| fail(e.to_string()))?;
        let mu0 = net.encode_mu(frame0).map_err(|e| fail(e.to_string()))?;
        let mut z_of: Vec<Vec<&[f32]>> = vec![vec![mu0.as_slice()]; cands.len()];
        for ((i, _, _), mu) in frames.iter().zip(&mus) {
            z_of[*i].push(mu.as_slice());
        }
        // Rows [z_t | c_t | h_t] along the real actions, all candidates into one scorer call.
        let sd = d + 2 * m;
        let mut rows = Vec::new();
        let mut acts = Vec::new();
        let mut owner = Vec::new();
        let mut scratch = StepScratch::default();
        let tau = ctl.config().tau;
        let mut advance =
            |z: &[f32], a: &CarAction, c: &mut Vec<f32>, h: &mut Vec<f32>, z_next: &mut [f32]| {
                net.step_row(
                    z,
                    [a.steer, a.gas, a.brake],
                    c,
                    h,
                    tau,
                    z_next,
                    &mut scratch,
                );
            };
        let mut z1 = vec![0f32; d];
        for (i, zs) in z_of.iter().enumerate() {
            let (mut c, mut h) = (state.c.clone(), state.h.clone());
            for (t, z) in zs.iter().enumerate().take(fut[i].steps as usize) {
                let a = cands.seqs[i][t];
                rows.extend_from_slice(z);
                rows.extend_from_slice(&c);
                rows.extend_from_slice(&h);
                acts.push(a);
                owner.push(i);
                advance(z, &a, &mut c, &mut h, &mut z1);
            }
        }
        // Each candidate's open-loop dream from the real state, against its true μ.
        let mut paces = Vec::new();
        for (i, zs) in z_of.iter().enumerate() {
            let n = zs.len().saturating_sub(1);
            let (mut z, mut c, mut h) = (zs[0].to_vec(), state.c.clone(), state.h.clone());
            let mut dream = Vec::with_capacity(n);
            for a in cands.seqs[i].iter().take(n) {
                advance(&z, a, &mut c, &mut h, &mut z1);
                std::mem::swap(&mut z, &mut z1);
                dream.push(z.clone());
            }
            let dream: Vec<&[f32]> = dream.iter().map(Vec::as_slice).collect();
            paces.push(dream_pace(&dream, zs, d).unwrap_or(f64::NAN));
        }
        let r = self
            .reward
            .rewards(&rows, sd, &acts)
            .map_err(|e| fail(e.to_string()))?;
        let mut rhat = vec![0f64; cands.len()];
        for (v, &i) in r.iter().zip(&owner) {
            rhat[i] += f64::from(*v);
        }
        let mut rd = ReplanDiagnosis::new(
            self.t,
            plan.best,
            plan.scores.iter().map(|&s| f64::from(s)).collect(),
            fut.iter().map(|f| f.score).collect(),
            rhat,
        );
        rd.pace = Some(mean_defined(
            paces.iter().map(|&p| p.is_finite().then_some(p)),
        ))
        .filter(|p| p.is_finite());
        rd.paces = paces;
        Ok(rd)
    }
}

/// The planner setup of an MPC policy.
pub fn plan_spec(mpc: &Mpc) -> PlanSpec {
    let ctl = mpc.controller();
    PlanSpec {
        env: ctl.config().env,
        horizon: ctl.horizon(),
        replan_every: ctl.config().replan_every,
        seed: ctl.config().seed,
    }
}

impl Policy for DiagnosedMpc {
    fn name(&self) -> String {
        self.mpc.name()
    }
    fn reset(&mut self, seed: u64) {
        self.mpc.reset(seed);
        // The same stream as the controller's, so the diagnosis sees its candidates.
        self.sampler.reseed(episode_stream_seed(
            self.mpc.controller().config().seed,
            seed,
        ));
        self.replans = 0;
        self.t = 0;
        self.sink
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner)
            .push(EpisodeDiagnosis {
                seed,
                ..Default::default()
            });
    }
    fn act(&mut self, obs: &Observation<'_>) -> Result<CarAction, PolicyError> {
        let before = self.mpc.controller().stats().replans;
        let snap = {
            let s = lock(&self.shadow);
            (s.in_sync() && s.frame() == obs.frame)
                .then(|| s.snapshot())
                .flatten()
        };
        let out = self.mpc.act(obs);
        let replanned = self.mpc.controller().stats().replans > before;
        if replanned {
            // Drawn at every replan, as the controller draws, diagnosed or not.
            let cands = self.sampler.sample();
            let k = self.replans;
            self.replans += 1;
            let t0 = Instant::now();
            let rec = match &snap {
                Some(snap) if k.is_multiple_of(self.every as u64) => {
                    Some(self.diagnose(snap, obs.frame, &cands))
                }
                _ => None,
            };
            let secs = t0.elapsed().as_secs_f64();
            let mut sink = self
                .sink
                .lock()
                .unwrap_or_else(std::sync::PoisonError::into_inner);
            if let Some(ep) = sink.last_mut() {
                ep.replans += 1;
                ep.secs += secs;
                match rec {
                    Some(Ok(r)) => ep.records.push(r),
                    Some(Err(e)) => {
                        tracing::warn!("{e}");
                        ep.skipped += 1;
                    }
                    None if snap.is_none() => ep.skipped += 1,
                    None => {}
                }
            }
        }
        self.t += 1;
        out
    }
    fn executed(&mut self, a: &CarAction) {
        self.mpc.executed(a);
    }
    fn episode_extras(&self) -> Vec<(String, f64)> {
        let mut x = self.mpc.episode_extras();
        let sink = self
            .sink
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        if let Some(ep) = sink.last() {
            let s = ep.summary();
            x.push(("rho_plan".into(), s.rho_plan));
            x.push(("true_best".into(), s.true_best));
            x.push(("rho_reward".into(), s.rho_reward));
            x.push(("dream_pace".into(), s.pace));
        }
        x
    }
}

/// Settings printed with the report.
#[derive(Debug, Clone, PartialEq)]
pub struct ReportSettings {
    /// Title line.
    pub title: String,
    /// H, R, S.
    pub spec: PlanSpec,
    /// The oracle's H (the planner's unless asked otherwise).
    pub oracle_horizon: usize,
    /// Candidates per replan.
    pub candidates: usize,
    /// k.
    pub every: usize,
    /// The rule.
    pub rule: TrueRule,
    /// Steps the shadow compared and how many differed.
    pub compared: u64,
    /// Of them, mismatches.
    pub mismatches: u64,
}

fn f(x: f64, p: usize) -> String {
    if x.is_finite() {
        format!("{x:.p$}")
    } else {
        "–".into()
    }
}

fn csv_f(x: f64) -> String {
    if x.is_finite() {
        format!("{x:.6}")
    } else {
        String::new()
    }
}

/// The files of a report.
#[derive(Debug, Clone)]
pub struct ReportFiles {
    /// diagnose.md
    pub markdown: PathBuf,
    /// diagnose.csv (per episode)
    pub csv: PathBuf,
    /// diagnose-replans.csv (per diagnosed replan)
    pub replans_csv: PathBuf,
}

/// The markdown of the diagnostics: the oracle against the learned MPC (and every other method
/// of `results`), then the per-episode fidelity table with its means.
pub fn markdown(
    results: &[EpisodeResult],
    diags: &[EpisodeDiagnosis],
    s: &ReportSettings,
) -> String {
    let mut md = format!("# {}\n\n", s.title);
    md.push_str(&format!(
        "Planner: S = {}, H = {}, replan every R = {} (candidate seed {}). True rule: the simulator's step reward{}; a candidate that leaves the playfield inside the horizon scores its remaining steps as off-road.\n\n",
        s.candidates,
        s.spec.horizon,
        s.spec.replan_every,
        s.spec.seed,
        if s.rule.grass_penalty == 0.0 {
            String::new()
        } else {
            format!(" − {} per off-road step", s.rule.grass_penalty)
        }
    ));
    md.push_str(&format!(
        "## Oracle MPC (the simulator as the model, H = {}) and the other methods\n\n",
        s.oracle_horizon
    ));
    md.push_str("| method | episodes | mean return | median return | mean grass rate | mean tiles |\n|---|---:|---:|---:|---:|---:|\n");
    for m in crate::eval::method_order(results) {
        let mut rets: Vec<f64> = results
            .iter()
            .filter(|r| r.method == m)
            .map(|r| r.episode_return)
            .collect();
        rets.sort_by(f64::total_cmp);
        let mine: Vec<&EpisodeResult> = results.iter().filter(|r| r.method == m).collect();
        let median = dropj_stats::quantile(&rets, 0.5).unwrap_or(f64::NAN);
        md.push_str(&format!(
            "| {m} | {} | {} | {} | {} % | {} |\n",
            mine.len(),
            f(crate::eval::mean(rets.iter().copied()), 1),
            f(median, 1),
            f(
                100.0 * crate::eval::mean(mine.iter().map(|r| r.grass_rate)),
                2
            ),
            f(
                crate::eval::mean(mine.iter().map(|r| f64::from(r.tiles))),
                1
            ),
        ));
    }
    md.push('\n');
    if !diags.is_empty() {
        md.push_str(&format!(
            "## Fidelity of the learned MPC's planning ({}, true scores from snapshot rollouts)\n\n",
            match s.every {
                1 => "every replan".to_string(),
                2 => "every 2nd replan".to_string(),
                3 => "every 3rd replan".to_string(),
                k => format!("every {k}th replan"),
            }
        ));
        md.push_str("ρ: Spearman rank correlation over the candidates of one replan, averaged over the replans where it is defined. *plan* = ρ(dream score, true score); *reward* = ρ(Σ r̂ of the real rollout's states, true score); *model* = ρ(dream score, Σ r̂ of the real states): the world model's share alone. *undefined*: replans without a ρ plan (all true or all dream scores equal). *decisive*: replans whose true scores differ; over them, *best* / *top 3*: the dream's pick is the true best / within the true top 3 (no candidate, or fewer than 3, truly better), and *regret*: true score of the true best − of the pick. *pace*: how far each candidate's open-loop dream keeps up with its true future (the true step whose μ lies nearest the dream's last latent, over the steps dreamt; 1 keeps pace, less lags), mean over the candidates and replans.\n\n");
        md.push_str("| seed | replans | diagnosed | ρ plan | undefined | decisive | best | top 3 | regret | ρ reward | ρ model | pace |\n|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|\n");
        let sums: Vec<EpisodeSummary> = diags.iter().map(EpisodeDiagnosis::summary).collect();
        for (d, x) in diags.iter().zip(&sums) {
            md.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} % | {} % | {} | {} | {} | {} |\n",
                d.seed,
                d.replans,
                x.diagnosed,
                f(x.rho_plan, 3),
                x.undefined,
                x.decisive,
                f(100.0 * x.true_best, 1),
                f(100.0 * x.true_top3, 1),
                f(x.regret, 2),
                f(x.rho_reward, 3),
                f(x.rho_model, 3),
                f(x.pace, 3)
            ));
        }
        let m = |g: fn(&EpisodeSummary) -> f64| {
            let v: Vec<f64> = sums.iter().map(g).filter(|v| v.is_finite()).collect();
            if v.is_empty() {
                f64::NAN
            } else {
                v.iter().sum::<f64>() / v.len() as f64
            }
        };
        md.push_str(&format!(
            "| **mean** (counts: total) | {} | {} | {} | {} | {} | {} % | {} % | {} | {} | {} | {} |\n\n",
            diags.iter().map(|d| d.replans).sum::<u64>(),
            sums.iter().map(|x| x.diagnosed).sum::<usize>(),
            f(m(|x| x.rho_plan), 3),
            sums.iter().map(|x| x.undefined).sum::<usize>(),
            sums.iter().map(|x| x.decisive).sum::<usize>(),
            f(100.0 * m(|x| x.true_best), 1),
            f(100.0 * m(|x| x.true_top3), 1),
            f(m(|x| x.regret), 2),
            f(m(|x| x.rho_reward), 3),
            f(m(|x| x.rho_model), 3),
            f(m(|x| x.pace), 3)
        ));
        md.push_str(&format!(
            "Diagnostics took {:.1} s; {} replans skipped.\n\n",
            diags.iter().map(|d| d.secs).sum::<f64>(),
            diags.iter().map(|d| d.skipped).sum::<u64>()
        ));
    }
    md.push_str(&format!(
        "The in-process simulator matched the bus simulator on {} of {} compared steps.\n",
        s.compared - s.mismatches,
        s.compared
    ));
    md
}

/// Writes `diagnose.md`, `diagnose.csv` (one row per MPC episode) and `diagnose-replans.csv`
/// (one row per diagnosed replan) into `dir`; returns the markdown and the paths.
pub fn write_report(
    dir: &Path,
    results: &[EpisodeResult],
    diags: &[EpisodeDiagnosis],
    s: &ReportSettings,
) -> std::io::Result<(String, ReportFiles)> {
    std::fs::create_dir_all(dir)?;
    let md = markdown(results, diags, s);
    let files = ReportFiles {
        markdown: dir.join("diagnose.md"),
        csv: dir.join("diagnose.csv"),
        replans_csv: dir.join("diagnose-replans.csv"),
    };
    std::fs::write(&files.markdown, &md)?;
    let mut csv = String::from(
        "seed,replans,diagnosed,rho_plan,undefined,decisive,true_best,true_top3,regret,rho_reward,rho_model,skipped,secs,pace\n",
    );
    for d in diags {
        let x = d.summary();
        csv.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{},{},{:.3},{}\n",
            d.seed,
            d.replans,
            x.diagnosed,
            csv_f(x.rho_plan),
            x.undefined,
            x.decisive,
            csv_f(x.true_best),
            csv_f(x.true_top3),
            csv_f(x.regret),
            csv_f(x.rho_reward),
            csv_f(x.rho_model),
            d.skipped,
            d.secs,
            csv_f(x.pace)
        ));
    }
    std::fs::write(&files.csv, csv)?;
    let mut rc = String::from(
        "seed,step,best,rho_plan,rho_reward,rho_model,decisive,true_best,true_top3,regret,dream,truth,rhat,pace,paces\n",
    );
    let join = |v: &[f64]| {
        v.iter()
            .map(|x| format!("{x:.4}"))
            .collect::<Vec<_>>()
            .join(" ")
    };
    for d in diags {
        for r in &d.records {
            let o = |x: Option<f64>| x.map(csv_f).unwrap_or_default();
            rc.push_str(&format!(
                "{},{},{},{},{},{},{},{},{},{},{},{},{},{},{}\n",
                d.seed,
                r.step,
                r.best,
                o(r.rho_plan),
                o(r.rho_reward),
                o(r.rho_model),
                u8::from(r.decisive),
                u8::from(r.true_best),
                u8::from(r.true_top3),
                r.regret,
                join(&r.dream),
                join(&r.truth),
                join(&r.rhat),
                o(r.pace),
                join(&r.paces)
            ));
        }
    }
    std::fs::write(&files.replans_csv, rc)?;
    Ok((md, files))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn dream_pace_is_one_for_a_dream_that_keeps_up_and_less_for_one_that_lags() {
        let truth: Vec<Vec<f32>> = (0..15).map(|k| vec![0.1 * k as f32, 1.0]).collect();
        let t: Vec<&[f32]> = truth.iter().map(Vec::as_slice).collect();
        let keep: Vec<&[f32]> = t[1..].to_vec();
        assert_eq!(dream_pace(&keep, &t, 2), Some(1.0));
        // Half the true speed: after 14 steps the dream is where the truth was after 7.
        let half: Vec<Vec<f32>> = (1..15).map(|j| vec![0.05 * j as f32, 1.0]).collect();
        let h: Vec<&[f32]> = half.iter().map(Vec::as_slice).collect();
        assert_eq!(dream_pace(&h, &t, 2), Some(0.5));
        // A true future cut short (the episode ended): only the steps both have count.
        assert_eq!(dream_pace(&keep, &t[..5], 2), Some(1.0));
        assert_eq!(dream_pace(&keep, &t[..1], 2), None);
        assert_eq!(dream_pace(&[], &t, 2), None);
    }

    #[test]
    fn a_replans_figures_from_its_scores() {
        let dream = vec![5.0, 4.0, 3.0, 2.0, 1.0];
        let truth = vec![0.0, 10.0, 20.0, 30.0, 40.0];
        let r = ReplanDiagnosis::new(0, 0, dream.clone(), truth.clone(), truth.clone());
        assert_eq!(r.rho_plan, Some(-1.0));
        assert_eq!(r.rho_reward, Some(1.0));
        assert_eq!(r.rho_model, Some(-1.0));
        assert!(!r.true_best && !r.true_top3);
        assert_eq!(r.regret, 40.0);
        let r = ReplanDiagnosis::new(0, 2, dream, truth.clone(), vec![1.0; 5]);
        assert!(!r.true_best && r.true_top3, "two score higher");
        assert_eq!(r.rho_reward, None, "a constant sample has no ρ");
        // Ties: the pick is a true best when nobody scores higher.
        let r = ReplanDiagnosis::new(
            0,
            1,
            vec![0.0, 1.0, 0.5],
            vec![3.0, 3.0, 1.0],
            truth[..3].to_vec(),
        );
        assert!(r.true_best && r.regret == 0.0);
        let ep = EpisodeDiagnosis {
            seed: 1,
            replans: 2,
            records: vec![r.clone(), r],
            ..Default::default()
        };
        let s = ep.summary();
        assert_eq!((s.diagnosed, s.true_best, s.undefined), (2, 1.0, 0));
        assert_eq!(s.decisive, 2);
        // A replan whose true scores are all equal decides nothing.
        let flat = ReplanDiagnosis::new(0, 1, vec![0.0, 1.0, 0.5], vec![0.0; 3], vec![0.0; 3]);
        assert!(!flat.decisive && flat.rho_plan.is_none() && flat.true_best);
        let ep = EpisodeDiagnosis {
            records: vec![flat],
            ..Default::default()
        };
        assert!(
            ep.summary().true_best.is_nan(),
            "no decisive replan: no share"
        );
        assert_eq!(argmax_first(&[1.0, 3.0, 3.0, 2.0]), 1);
        assert_eq!(argmax_first(&[0.0, 0.0]), 0);
    }
}
