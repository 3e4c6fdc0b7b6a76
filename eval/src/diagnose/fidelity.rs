//! The figures of a diagnosed replan and of an episode: Spearman ρ of dream, reward and true
//! scores, whether the dream's pick is the true best, regret, and the dream's pace.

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
    let k = dropj_model_wm::dream::matched_steps(dream[n - 1], &real, d);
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

pub(crate) fn mean_defined(xs: impl Iterator<Item = Option<f64>>) -> f64 {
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
