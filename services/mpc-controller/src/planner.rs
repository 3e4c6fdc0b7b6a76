//! The planner of §7: every candidate is rolled out from the real state (z, c, h) with the
//! deterministic τ-mixture mean, and scored as Σ_{t<H} r(s_t, a_t) — s_0 the real state with
//! the first action, s_H never scored — by a [`Scorer`]; the highest score wins and ties go to
//! the first candidate (the constant `[0, 0.2, 0]`).
//!
//! **Batched, no repeated work, both cores.** The rollout is deterministic, so two candidates
//! whose first t actions agree are in the same state at step t, and a row (s_t, a_t) is a
//! function of the action prefix a_0 … a_t alone. The planner therefore steps and scores each
//! distinct prefix once: at step t the batch is the distinct prefixes of length t + 1 (with
//! the paper's set 9 rows at t = 0, since six two-stage candidates start with a constant
//! candidate's action, and about 172 rows instead of 225 over H = 15), all steps' rows go to
//! the scorer in one call, and each candidate's score is the sum of its H rows, in step order.
//! Candidates with different first actions share no row, so the set is split into one part
//! per core (whole first-action groups, balanced by row count), each rolled out and scored as
//! one batch on its own thread, with a single join at the end. The result is the one the
//! one-candidate-at-a-time loop of the original gives (tested against it).
//!
//! Beyond the paper: [`Planner::plan_cem`], the cross-entropy method over the same horizon and
//! the same scorer.

use dropj_env::keyboard::scale_action;
use dropj_model_reward::checkpoint::RewardModel;
use dropj_model_reward::mlp::PackedMlp;
use dropj_model_wm::WorldModelState;
use dropj_protocol::msg::CarAction;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rayon::prelude::*;

use crate::MpcError;
use crate::candidates::CandidateSet;
use crate::error::check_finite;
use dropj_model_wm::hostnet::{ACTION_DIM, HostWorldModel, StepScratch};

/// Per-row rewards of rolled-out states: what a candidate's score sums. Called from the
/// planner's worker threads (a few calls per replan, each on an even share of its rows), hence
/// `&self` and `Sync`.
pub trait Scorer: Sync {
    /// r(s, a) for each of the `actions.len()` rows: `states` is `[n, state_dim]`, each row
    /// `[z | c | h]` (z first, `z_dim` values), `actions` raw (unscaled).
    fn rewards(
        &self,
        states: &[f32],
        state_dim: usize,
        actions: &[CarAction],
    ) -> Result<Vec<f32>, MpcError>;

    /// A name for logs and errors.
    fn name(&self) -> &str;

    /// Beyond the paper, for the agreement tie rule ([`PlannerConfig::tie_agreement`]): the
    /// rewards and, beside them, each member's own rewards of the same rows, `k · n` values
    /// member-major, with k. A scorer without members (the default) gives k = 0.
    fn rewards_by_member(
        &self,
        states: &[f32],
        state_dim: usize,
        actions: &[CarAction],
    ) -> Result<(Vec<f32>, Vec<f32>, usize), MpcError> {
        Ok((self.rewards(states, state_dim, actions)?, Vec::new(), 0))
    }
}

/// The paper's scorer: the learned reward model. Preference ensemble: the members' mean r̂ of
/// `[s, scale(a)]`; sparse classifier: the class reward (−1, 0, +10) of `[s, a]` raw.
#[derive(Debug, Clone)]
pub struct RewardScorer {
    model: RewardModel,
    /// A preference ensemble's members, packed once for the planner's products.
    members: Vec<PackedMlp>,
    pessimism: f32,
}

impl RewardScorer {
    /// Wraps a loaded reward model.
    pub fn new(model: RewardModel) -> RewardScorer {
        let members = match &model {
            RewardModel::Preference(m) => (0..m.members())
                .map(|i| m.spec().pack(m.member(i)))
                .collect(),
            RewardModel::Sparse(_) => Vec::new(),
        };
        RewardScorer {
            model,
            members,
            pessimism: 0.0,
        }
    }

    /// Beyond the paper: each step's reward is the ensemble's mean less `kappa` times the
    /// members' standard deviation (a lower confidence bound; 0, the paper: the mean). States
    /// the labels never covered, where the members disagree, then score lower.
    pub fn with_pessimism(mut self, kappa: f32) -> RewardScorer {
        self.pessimism = kappa;
        self
    }

    /// The model.
    pub fn model(&self) -> &RewardModel {
        &self.model
    }
}

impl RewardScorer {
    /// The rewards of the rows and, when `keep` is set, each preference member's own rewards
    /// (member-major) with their count.
    fn score(
        &self,
        states: &[f32],
        state_dim: usize,
        actions: &[CarAction],
        keep: bool,
    ) -> Result<(Vec<f32>, Vec<f32>, usize), MpcError> {
        let n = actions.len();
        let width = state_dim + ACTION_DIM;
        if states.len() != n * state_dim || self.model.input() != width {
            return Err(MpcError::Shape(format!(
                "scorer fed {} state values for {n} rows of {state_dim}; the reward model takes {}",
                states.len(),
                self.model.input()
            )));
        }
        let scaled = matches!(self.model, RewardModel::Preference(_));
        let mut rows = Vec::with_capacity(n * width);
        for (s, a) in states.chunks_exact(state_dim).zip(actions) {
            rows.extend_from_slice(s);
            let a = if scaled { scale_action(a) } else { *a };
            rows.extend_from_slice(&[a.steer, a.gas, a.brake]);
        }
        check_finite("reward rows", &rows)?;
        match &self.model {
            // The members one after the other on this thread (the planner already splits the
            // rows over the cores); the mean as the ensemble's `reward` takes it.
            RewardModel::Preference(_) => {
                let k = self.members.len() as f32;
                let mut out = vec![0f32; n];
                let mut sq = vec![0f32; if self.pessimism != 0.0 { n } else { 0 }];
                let mut kept = Vec::with_capacity(if keep { self.members.len() * n } else { 0 });
                for member in &self.members {
                    let r = member.forward(&rows, n);
                    for (o, v) in out.iter_mut().zip(&r) {
                        *o += v / k;
                    }
                    for (q, v) in sq.iter_mut().zip(&r) {
                        *q += v * v / k;
                    }
                    if keep {
                        kept.extend_from_slice(&r);
                    }
                }
                for (o, q) in out.iter_mut().zip(&sq) {
                    *o -= self.pessimism * (q - *o * *o).max(0.0).sqrt();
                }
                let k = if keep { self.members.len() } else { 0 };
                Ok((out, kept, k))
            }
            RewardModel::Sparse(m) => m
                .class_reward(&rows)
                .map(|r| (r, Vec::new(), 0))
                .map_err(|e| MpcError::Reward(e.to_string())),
        }
    }
}

impl Scorer for RewardScorer {
    fn rewards(
        &self,
        states: &[f32],
        state_dim: usize,
        actions: &[CarAction],
    ) -> Result<Vec<f32>, MpcError> {
        self.score(states, state_dim, actions, false)
            .map(|(r, _, _)| r)
    }

    fn rewards_by_member(
        &self,
        states: &[f32],
        state_dim: usize,
        actions: &[CarAction],
    ) -> Result<(Vec<f32>, Vec<f32>, usize), MpcError> {
        self.score(states, state_dim, actions, true)
    }

    fn name(&self) -> &str {
        match self.model {
            RewardModel::Preference(_) => "preference ensemble",
            RewardModel::Sparse(_) => "sparse classifier",
        }
    }
}

/// Settings of the planner.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PlannerConfig {
    /// Temperature of the mixture mean (0.1 in the paper).
    pub tau: f32,
    /// Beyond the paper: a candidate within this much of the best score counts as tied, and
    /// ties go to the first candidate (0: exact ties only, the paper's rule).
    pub tie_tolerance: f32,
    /// Beyond the paper: the winner must also beat the first candidate in each ensemble
    /// member's own score; where a member scores the first candidate at least as high, the
    /// members disagree that the winner is better, and the first candidate is taken (false,
    /// the paper: the mean decides alone). Scorers without members are unaffected.
    pub tie_agreement: bool,
    /// Beyond the paper: a winner whose first action brakes must beat the best candidate whose
    /// first action does not by more than this, else that candidate is taken (0, the paper:
    /// no margin). For rewards learnt from a D whose player never braked: what they make of the
    /// slower states a brake leads to is extrapolation.
    pub brake_margin: f32,
}

impl Default for PlannerConfig {
    fn default() -> PlannerConfig {
        PlannerConfig {
            tau: 0.1,
            tie_tolerance: 0.0,
            tie_agreement: false,
            brake_margin: 0.0,
        }
    }
}

/// The cross-entropy method over the same horizon (an option beyond the paper): per step a
/// Gaussian over (steer, gas, brake), `population` sequences drawn and clamped to the action
/// box per iteration, refitted to the best `elites`; the first iteration's mean is
/// `[0, 0.2, 0]` held.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct CemConfig {
    /// Sequences per iteration.
    pub population: usize,
    /// Sequences the distribution is refitted to.
    pub elites: usize,
    /// Iterations.
    pub iterations: usize,
    /// Initial standard deviations of (steer, gas, brake).
    pub init_std: [f32; 3],
}

impl Default for CemConfig {
    fn default() -> CemConfig {
        CemConfig {
            population: 30,
            elites: 6,
            iterations: 3,
            init_std: [0.6, 0.15, 0.1],
        }
    }
}

/// The winner of `scores`: the first candidate within `tolerance` of the highest score (0: the
/// first of the highest, the paper's tie rule).
pub fn pick(scores: &[f32], tolerance: f32) -> usize {
    let top = scores.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    scores
        .iter()
        .position(|&s| s >= top - tolerance)
        .unwrap_or(0)
}

/// The winner under the agreement rule: [`pick`]'s winner if every member's own score
/// (`members[m][candidate]`) puts it above the first candidate, else the first candidate.
/// With no members it is [`pick`]'s.
pub fn pick_agreed(scores: &[f32], tolerance: f32, members: &[Vec<f32>]) -> usize {
    let best = pick(scores, tolerance);
    let agreed = members
        .iter()
        .all(|m| matches!((m.get(best), m.first()), (Some(b), Some(f)) if b > f));
    if agreed { best } else { 0 }
}

/// `best`, unless its first action brakes and it beats the best candidate whose first action
/// does not (the first of the highest) by `margin` or less: then that one. A margin of 0, or a
/// set where every candidate brakes first, leaves `best`.
pub fn unless_brake_wins_clearly(
    scores: &[f32],
    best: usize,
    cands: &CandidateSet,
    margin: f32,
) -> usize {
    let brakes = |i: usize| {
        cands
            .seqs
            .get(i)
            .and_then(|q| q.first())
            .is_some_and(|a| a.brake > 0.0)
    };
    if margin <= 0.0 || !brakes(best) {
        return best;
    }
    let rolling = (0..scores.len())
        .filter(|&i| !brakes(i))
        .fold(None, |top: Option<usize>, i| match top {
            Some(t) if scores[t] >= scores[i] => Some(t),
            _ if scores[i].is_nan() => top,
            _ => Some(i),
        });
    match rolling {
        Some(r) if scores[best] - scores[r] <= margin => r,
        _ => best,
    }
}

/// The outcome of one replan.
#[derive(Debug, Clone, PartialEq)]
pub struct Plan {
    /// Index of the winning candidate.
    pub best: usize,
    /// Every candidate's score, in candidate order.
    pub scores: Vec<f32>,
    /// With the agreement rule, each member's own score of every candidate
    /// (`member_scores[m][candidate]`); empty otherwise.
    pub member_scores: Vec<Vec<f32>>,
    /// The winner's H raw actions.
    pub actions: Vec<CarAction>,
    /// The winner's predicted latents z_0 (the real μ) … z_H.
    pub latents: Vec<Vec<f32>>,
    /// Distinct rows that were scored (≤ S·H).
    pub rows: usize,
    /// Rows the MDN-RNN stepped: the distinct rows of steps 0 … H−2 (the last step's rows are
    /// scored, not stepped) and the winner's one step to z_H.
    pub stepped: usize,
}

/// The planner: the host world model and its work buffers.
#[derive(Debug, Clone)]
pub struct Planner {
    net: HostWorldModel,
    cfg: PlannerConfig,
    scratch: StepScratch,
}

fn action_key(a: &CarAction) -> [u32; 3] {
    [a.steer.to_bits(), a.gas.to_bits(), a.brake.to_bits()]
}

impl Planner {
    /// A planner over `net`.
    pub fn new(net: HostWorldModel, cfg: PlannerConfig) -> Planner {
        Planner {
            net,
            cfg,
            scratch: StepScratch::default(),
        }
    }

    /// The host world model.
    pub fn net(&self) -> &HostWorldModel {
        &self.net
    }

    /// The settings.
    pub fn config(&self) -> PlannerConfig {
        self.cfg
    }

    fn check_state(&self, s: &WorldModelState) -> Result<(), MpcError> {
        let (d, m) = (self.net.z_dim(), self.net.hidden());
        if s.z.len() != d || s.c.len() != m || s.h.len() != m {
            return Err(MpcError::Shape(format!(
                "state has z {}, c {}, h {}; the world model needs z {d}, c {m}, h {m}",
                s.z.len(),
                s.c.len(),
                s.h.len()
            )));
        }
        check_finite("state z", &s.z)?;
        check_finite("state c", &s.c)?;
        check_finite("state h", &s.h)
    }

    /// One replan: scores every candidate of `cands` from `state` with `scorer`.
    ///
    /// Runs on a worker of the current rayon pool (`rayon::scope`: in place when called from
    /// one), so that a caller outside the pool is not a third thread beside its two workers.
    pub fn plan(
        &mut self,
        state: &WorldModelState,
        cands: &CandidateSet,
        scorer: &dyn Scorer,
    ) -> Result<Plan, MpcError> {
        rayon::scope(|_| self.plan_here(state, cands, scorer))
    }

    fn plan_here(
        &mut self,
        state: &WorldModelState,
        cands: &CandidateSet,
        scorer: &dyn Scorer,
    ) -> Result<Plan, MpcError> {
        self.check_state(state)?;
        let (s_n, h_n) = (cands.len(), cands.horizon);
        if s_n == 0 || h_n == 0 || cands.seqs.iter().any(|q| q.len() != h_n) {
            return Err(MpcError::Shape(format!(
                "candidate set of {s_n} sequences is not [S ≥ 1][H = {h_n} ≥ 1]"
            )));
        }
        // Candidates with different first actions share no row: one part per core, whole
        // first-action groups each, balanced by their row counts.
        let mut groups: Vec<([u32; 3], Vec<usize>)> = Vec::new();
        for (i, q) in cands.seqs.iter().enumerate() {
            let key = action_key(&q[0]);
            match groups.iter_mut().find(|(k, _)| *k == key) {
                Some((_, members)) => members.push(i),
                None => groups.push((key, vec![i])),
            }
        }
        let mut sized: Vec<(usize, Vec<usize>)> = groups
            .into_iter()
            .map(|(_, members)| (prefix_rows(cands, &members), members))
            .collect();
        sized.sort_by_key(|s| std::cmp::Reverse(s.0));
        let parts_n = rayon::current_num_threads().clamp(1, sized.len());
        let mut parts: Vec<(usize, Vec<usize>)> = vec![(0, Vec::new()); parts_n];
        for (rows, members) in sized {
            let lightest = (0..parts_n).min_by_key(|&p| parts[p].0).unwrap_or(0);
            parts[lightest].0 += rows;
            parts[lightest].1.extend(members);
        }
        let net = &self.net;
        let tau = self.cfg.tau;
        let rolled: Vec<Rollout> = parts
            .par_iter()
            .map(|(_, members)| rollout(net, tau, state, cands, members))
            .collect();
        // The scoring is two thirds of a replan and its rows are independent: split them
        // evenly over the cores, whichever part they came from (the parts' row counts differ
        // by up to a fifth).
        let total: usize = rolled.iter().map(|r| r.actions.len()).sum();
        let share = total.div_ceil(parts_n.max(1)).max(1);
        let mut jobs: Vec<(usize, usize, usize)> = Vec::new();
        let mut filled = 0;
        for (p, r) in rolled.iter().enumerate() {
            let mut lo = 0;
            while lo < r.actions.len() {
                let hi = (lo + share - filled % share).min(r.actions.len());
                jobs.push((p, lo, hi));
                filled += hi - lo;
                lo = hi;
            }
        }
        let sd = net.state_dim();
        let by_member = self.cfg.tie_agreement;
        let rewarded: Vec<Result<Scored, MpcError>> = jobs
            .par_iter()
            .map(|&(p, lo, hi)| {
                let r = &rolled[p];
                score_rows(
                    scorer,
                    &r.states[lo * sd..hi * sd],
                    sd,
                    &r.actions[lo..hi],
                    by_member,
                )
            })
            .collect();
        let mut rewards: Vec<Vec<f32>> = rolled
            .iter()
            .map(|r| Vec::with_capacity(r.actions.len()))
            .collect();
        // Per part, per member: its rewards of the part's rows (agreement rule only).
        let mut member_rewards: Vec<Vec<Vec<f32>>> = vec![Vec::new(); rolled.len()];
        for (&(p, _, _), r) in jobs.iter().zip(rewarded) {
            let scored = r?;
            let n = scored.rewards.len();
            rewards[p].extend(scored.rewards);
            if scored.k > 0 && n > 0 {
                let mine = &mut member_rewards[p];
                mine.resize(scored.k, Vec::new());
                for (m, chunk) in scored.members.chunks_exact(n).enumerate() {
                    mine[m].extend_from_slice(chunk);
                }
            }
        }
        let rolled_n = rolled.len();
        let done = rolled
            .into_iter()
            .zip(rewards.iter().zip(&member_rewards))
            .map(|(r, (rw, mr))| r.into_part(rw, mr, sd, net.z_dim()));
        let mut scores = vec![0f32; s_n];
        let mut latents: Vec<Vec<Vec<f32>>> = vec![Vec::new(); s_n];
        let mut last: Vec<Vec<f32>> = vec![Vec::new(); s_n];
        let k = member_rewards.first().map_or(0, Vec::len);
        let whole = |p: usize| {
            member_rewards[p]
                .iter()
                .all(|m| m.len() == rewards[p].len())
        };
        if member_rewards.iter().any(|m| m.len() != k) || !(0..rolled_n).all(whole) {
            return Err(MpcError::Scorer {
                name: scorer.name().into(),
                why: "a different number of members for different rows".into(),
            });
        }
        let mut member_scores = vec![vec![0f32; s_n]; k];
        let (mut rows, mut stepped) = (0, 1);
        for mut part in done {
            rows += part.rows;
            stepped += part.stepped;
            for (j, &i) in part.members.iter().enumerate() {
                scores[i] = part.scores[j];
                latents[i] = std::mem::take(&mut part.latents[j]);
                last[i] = std::mem::take(&mut part.last[j]);
                for (all, mine) in member_scores.iter_mut().zip(&part.member_scores) {
                    all[i] = mine[j];
                }
            }
        }
        let best = pick_agreed(&scores, self.cfg.tie_tolerance, &member_scores);
        let best = unless_brake_wins_clearly(&scores, best, cands, self.cfg.brake_margin);
        // The winner's z_H: one more step from its last scored row (never scored itself).
        let (d, m) = (self.net.z_dim(), self.net.hidden());
        let row = &last[best];
        let act = &cands.seqs[best][h_n - 1];
        let (mut zl, mut cl, mut hl) = (vec![0f32; d], vec![0f32; m], vec![0f32; m]);
        self.net.step_mean(
            1,
            &row[..d],
            &[act.steer, act.gas, act.brake],
            &row[d..d + m],
            &row[d + m..],
            tau,
            &mut zl,
            &mut cl,
            &mut hl,
            &mut self.scratch,
        );
        let mut best_latents = std::mem::take(&mut latents[best]);
        best_latents.push(zl);
        Ok(Plan {
            best,
            scores,
            member_scores,
            actions: cands.seqs[best].clone(),
            latents: best_latents,
            rows,
            stepped,
        })
    }

    /// The cross-entropy method from `state` over `horizon` steps: the plan of the iteration
    /// whose winner scored highest (its `scores` are that iteration's population).
    pub fn plan_cem(
        &mut self,
        state: &WorldModelState,
        horizon: usize,
        cfg: &CemConfig,
        seed: u64,
        scorer: &dyn Scorer,
    ) -> Result<Plan, MpcError> {
        if cfg.population == 0 || cfg.elites == 0 || cfg.elites > cfg.population {
            return Err(MpcError::Shape(format!(
                "CEM needs 1 ≤ elites ({}) ≤ population ({})",
                cfg.elites, cfg.population
            )));
        }
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut mean = vec![[0.0f32, 0.2, 0.0]; horizon];
        let mut std = vec![cfg.init_std; horizon];
        let lo = [-1.0f32, 0.0, 0.0];
        let hi = [1.0f32, 1.0, 1.0];
        let mut best: Option<(f32, Plan)> = None;
        for _ in 0..cfg.iterations.max(1) {
            let mut seqs = Vec::with_capacity(cfg.population);
            // The current mean itself is always a member, so the plan never gets worse than it.
            seqs.push(
                mean.iter()
                    .map(|m| CarAction {
                        steer: m[0],
                        gas: m[1],
                        brake: m[2],
                    })
                    .collect::<Vec<_>>(),
            );
            while seqs.len() < cfg.population {
                seqs.push(
                    (0..horizon)
                        .map(|t| {
                            let v: [f32; 3] = std::array::from_fn(|j| {
                                let e: f32 = rng.sample(rand_distr::StandardNormal);
                                (mean[t][j] + std[t][j] * e).clamp(lo[j], hi[j])
                            });
                            CarAction {
                                steer: v[0],
                                gas: v[1],
                                brake: v[2],
                            }
                        })
                        .collect(),
                );
            }
            let set = CandidateSet { horizon, seqs };
            let plan = self.plan(state, &set, scorer)?;
            let mut order: Vec<usize> = (0..set.len()).collect();
            order.sort_by(|&x, &y| plan.scores[y].total_cmp(&plan.scores[x]).then(x.cmp(&y)));
            let elite = &order[..cfg.elites];
            for t in 0..horizon {
                for j in 0..3 {
                    let vals: Vec<f32> = elite
                        .iter()
                        .map(|&e| {
                            let a = &set.seqs[e][t];
                            [a.steer, a.gas, a.brake][j]
                        })
                        .collect();
                    let mu = vals.iter().sum::<f32>() / vals.len() as f32;
                    let var =
                        vals.iter().map(|v| (v - mu) * (v - mu)).sum::<f32>() / vals.len() as f32;
                    mean[t][j] = mu;
                    std[t][j] = var.sqrt().max(1e-3);
                }
            }
            let top = plan.scores[plan.best];
            if best.as_ref().is_none_or(|(s, _)| top > *s) {
                best = Some((top, plan));
            }
        }
        best.map(|(_, p)| p)
            .ok_or_else(|| MpcError::Shape("CEM ran no iteration".into()))
    }
}

/// Distinct action prefixes of lengths 1..=H among `members` of `cands`: the rows a rollout of
/// them steps and scores.
fn prefix_rows(cands: &CandidateSet, members: &[usize]) -> usize {
    let mut parent = vec![0usize; members.len()];
    let mut total = 0;
    for t in 0..cands.horizon {
        let mut keys: Vec<(usize, [u32; 3])> = Vec::with_capacity(members.len());
        for (j, &i) in members.iter().enumerate() {
            let key = (parent[j], action_key(&cands.seqs[i][t]));
            parent[j] = match keys.iter().position(|k| *k == key) {
                Some(u) => u,
                None => {
                    keys.push(key);
                    keys.len() - 1
                }
            };
        }
        total += keys.len();
    }
    total
}

/// One core's rollout of its candidates: every distinct row, scored or not yet.
struct Rollout {
    members: Vec<usize>,
    /// All scored rows' states, `[n, state_dim]`, and actions.
    states: Vec<f32>,
    actions: Vec<CarAction>,
    /// Each (member, step)'s row: `index[j · H + t]`.
    index: Vec<usize>,
    horizon: usize,
    stepped: usize,
}

/// What one core's share of a replan returns.
struct Part {
    members: Vec<usize>,
    scores: Vec<f32>,
    /// Per ensemble member m: the candidates' scores in its own rewards (agreement rule only).
    member_scores: Vec<Vec<f32>>,
    /// Per member: its z_0 … z_{H−1}.
    latents: Vec<Vec<Vec<f32>>>,
    /// Per member: its last scored row's state s_{H−1}.
    last: Vec<Vec<f32>>,
    rows: usize,
    stepped: usize,
}

/// What a scorer gave for some rows: their rewards and, for the agreement rule, its `k`
/// members' own (member-major).
struct Scored {
    rewards: Vec<f32>,
    members: Vec<f32>,
    k: usize,
}

/// The scorer's rewards of `actions.len()` rows (with its members' when `by_member`), checked
/// for count and finiteness.
fn score_rows(
    scorer: &dyn Scorer,
    states: &[f32],
    sd: usize,
    actions: &[CarAction],
    by_member: bool,
) -> Result<Scored, MpcError> {
    let (rewards, members, k) = if by_member {
        scorer.rewards_by_member(states, sd, actions)?
    } else {
        (scorer.rewards(states, sd, actions)?, Vec::new(), 0)
    };
    let n = actions.len();
    if rewards.len() != n || members.len() != k * n {
        return Err(MpcError::Scorer {
            name: scorer.name().into(),
            why: format!(
                "{} rewards and {} member rewards ({k} members) for {n} rows",
                rewards.len(),
                members.len()
            ),
        });
    }
    check_finite(&format!("rewards of {}", scorer.name()), &rewards)?;
    check_finite(&format!("member rewards of {}", scorer.name()), &members)?;
    Ok(Scored {
        rewards,
        members,
        k,
    })
}

impl Rollout {
    /// The members' scores (Σ_t r̂ of their rows, in f64), latents and last states, given
    /// the rewards `r` of every row (and each ensemble member's, `by_member[m]`, if any).
    fn into_part(self, r: &[f32], by_member: &[Vec<f32>], sd: usize, d: usize) -> Part {
        let h_n = self.horizon;
        let s_n = self.members.len();
        let sums = |r: &[f32]| -> Vec<f32> {
            (0..s_n)
                .map(|j| {
                    self.index[j * h_n..(j + 1) * h_n]
                        .iter()
                        .map(|&row| f64::from(r[row]))
                        .sum::<f64>() as f32
                })
                .collect()
        };
        let scores = sums(r);
        let member_scores = by_member.iter().map(|m| sums(m)).collect();
        let latents = (0..s_n)
            .map(|j| {
                self.index[j * h_n..(j + 1) * h_n]
                    .iter()
                    .map(|&row| self.states[row * sd..row * sd + d].to_vec())
                    .collect()
            })
            .collect();
        let last = (0..s_n)
            .map(|j| {
                let row = self.index[j * h_n + h_n - 1];
                self.states[row * sd..(row + 1) * sd].to_vec()
            })
            .collect();
        Part {
            members: self.members,
            scores,
            member_scores,
            latents,
            last,
            rows: self.actions.len(),
            stepped: self.stepped,
        }
    }
}

/// Rolls out `members` of `cands` from `state`, each distinct action prefix once.
fn rollout(
    net: &HostWorldModel,
    tau: f32,
    state: &WorldModelState,
    cands: &CandidateSet,
    members: &[usize],
) -> Rollout {
    let (s_n, h_n) = (members.len(), cands.horizon);
    let (d, m) = (net.z_dim(), net.hidden());
    let sd = net.state_dim();
    let mut scratch = StepScratch::default();
    // Distinct states of the current step, [U, sd] ([z | c | h] per row).
    let mut level: Vec<f32> = state.to_vec();
    // Each member's state at the current step (index into `level`).
    let mut parent = vec![0usize; s_n];
    // All scored rows: their state and action, and each (member, step)'s row.
    let mut rows_state: Vec<f32> = Vec::with_capacity(s_n * h_n * sd);
    let mut rows_action: Vec<CarAction> = Vec::with_capacity(s_n * h_n);
    let mut index = vec![0usize; s_n * h_n];
    let (mut z, mut a, mut c, mut h) = (Vec::new(), Vec::new(), Vec::new(), Vec::new());
    let (mut z2, mut c2, mut h2) = (Vec::new(), Vec::new(), Vec::new());
    let mut stepped = 0;
    for t in 0..h_n {
        // Distinct (state, action) pairs of this step, in first-seen member order.
        let mut keys: Vec<(usize, [u32; 3])> = Vec::with_capacity(s_n);
        let first_row = rows_action.len();
        let mut local = vec![0usize; s_n];
        for (j, &i) in members.iter().enumerate() {
            let act = &cands.seqs[i][t];
            let key = (parent[j], action_key(act));
            let u = match keys.iter().position(|k| *k == key) {
                Some(u) => u,
                None => {
                    keys.push(key);
                    let p = parent[j];
                    rows_state.extend_from_slice(&level[p * sd..(p + 1) * sd]);
                    rows_action.push(*act);
                    keys.len() - 1
                }
            };
            local[j] = u;
            index[j * h_n + t] = first_row + u;
        }
        if t + 1 == h_n {
            break;
        }
        // Step every distinct row to the next step's states.
        let u_n = keys.len();
        stepped += u_n;
        z.clear();
        a.clear();
        c.clear();
        h.clear();
        for r in first_row..first_row + u_n {
            let row = &rows_state[r * sd..(r + 1) * sd];
            z.extend_from_slice(&row[..d]);
            c.extend_from_slice(&row[d..d + m]);
            h.extend_from_slice(&row[d + m..]);
            let act = &rows_action[r];
            a.extend_from_slice(&[act.steer, act.gas, act.brake]);
        }
        z2.resize(u_n * d, 0.0);
        c2.resize(u_n * m, 0.0);
        h2.resize(u_n * m, 0.0);
        net.step_mean(
            u_n,
            &z,
            &a,
            &c,
            &h,
            tau,
            &mut z2,
            &mut c2,
            &mut h2,
            &mut scratch,
        );
        level.clear();
        for u in 0..u_n {
            level.extend_from_slice(&z2[u * d..(u + 1) * d]);
            level.extend_from_slice(&c2[u * m..(u + 1) * m]);
            level.extend_from_slice(&h2[u * m..(u + 1) * m]);
        }
        parent = local;
    }
    Rollout {
        members: members.to_vec(),
        states: rows_state,
        actions: rows_action,
        index,
        horizon: h_n,
        stepped,
    }
}

#[cfg(test)]
mod tests {
    use super::{CandidateSet, CarAction, pick, pick_agreed, unless_brake_wins_clearly};

    #[test]
    fn a_braking_winner_must_beat_the_best_rolling_candidate_by_the_margin() {
        let act = |gas: f32, brake: f32| CarAction {
            steer: 0.0,
            gas,
            brake,
        };
        let cands = CandidateSet {
            horizon: 1,
            seqs: vec![
                vec![act(0.2, 0.0)],
                vec![act(0.1, 0.2)],
                vec![act(0.1, 0.0)],
                vec![act(0.1, 0.2)],
            ],
        };
        // (scores, winner, margin, expected, why)
        let cases: [([f32; 4], usize, f32, usize, &str); 5] = [
            ([1.0, 1.5, 1.2, 1.1], 1, 0.0, 1, "no margin"),
            (
                [1.0, 1.5, 1.2, 1.1],
                1,
                0.2,
                1,
                "beats the best rolling one (1.2) by 0.3",
            ),
            (
                [1.0, 1.5, 1.2, 1.1],
                1,
                0.3,
                2,
                "by 0.3 only: the best rolling candidate",
            ),
            ([1.0, 1.5, 1.2, 1.1], 2, 1.0, 2, "a rolling winner stands"),
            (
                [1.2, 1.5, 1.2, 1.1],
                1,
                0.5,
                0,
                "the first of the best rolling ones",
            ),
        ];
        for (scores, best, margin, want, why) in cases {
            assert_eq!(
                unless_brake_wins_clearly(&scores, best, &cands, margin),
                want,
                "{why}"
            );
        }
        let all = CandidateSet {
            horizon: 1,
            seqs: vec![vec![act(0.1, 0.2)], vec![act(0.0, 0.5)]],
        };
        assert_eq!(
            unless_brake_wins_clearly(&[1.0, 2.0], 1, &all, 5.0),
            1,
            "nothing else"
        );
    }

    #[test]
    fn the_winner_must_beat_the_first_candidate_in_every_member() {
        let scores = [1.0, 3.0, 2.0];
        let agree = vec![vec![0.0, 2.0, 1.0], vec![1.0, 5.0, 0.0]];
        assert_eq!(
            pick_agreed(&scores, 0.0, &agree),
            1,
            "both members rank it higher"
        );
        let split = vec![vec![0.0, 2.0, 1.0], vec![5.0, 5.0, 0.0]];
        assert_eq!(
            pick_agreed(&scores, 0.0, &split),
            0,
            "one member scores the first as high: not agreed"
        );
        assert_eq!(
            pick_agreed(&scores, 0.0, &[]),
            1,
            "no members: the mean decides"
        );
        assert_eq!(
            pick_agreed(&scores, 2.5, &agree),
            0,
            "the tolerance still ties first"
        );
        let nan = vec![vec![0.0, f32::NAN, 1.0]];
        assert_eq!(pick_agreed(&scores, 0.0, &nan), 0, "a NaN never agrees");
    }

    #[test]
    fn the_first_candidate_within_the_tolerance_wins() {
        let scores = [1.0, 3.0, 2.9, 3.0];
        assert_eq!(pick(&scores, 0.0), 1, "exact ties: the first of the best");
        assert_eq!(pick(&scores, 0.2), 1);
        assert_eq!(pick(&scores, 2.0), 0, "the first candidate is near enough");
        assert_eq!(pick(&[f32::NAN, 1.0], 0.0), 1, "a NaN score never wins");
    }
}
