//! [`DiagnosedMpc`]: the learned MPC unchanged, diagnosed at every k-th replan.

use std::path::Path;
use std::sync::{Arc, Mutex};
use std::time::Instant;

use dropj_model_reward::checkpoint as reward_ckpt;
use dropj_protocol::msg::CarAction;
use dropj_simulator::Snapshot;
use rayon::prelude::*;

use dropj_model_wm::hostnet::StepScratch;
use dropj_mpc_controller::candidates::{CandidateSampler, CandidateSet, episode_stream_seed};
use dropj_mpc_controller::planner::{RewardScorer, Scorer};
use dropj_mpc_controller::policy::{Mpc, Observation, Policy, PolicyError};

use super::*;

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
        if ctl.config().mode != dropj_mpc_controller::controller::PlanMode::Paper {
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
