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

mod diagnosed;
mod fidelity;
mod oracle;
mod report;
mod shadow;
mod truth;

pub use diagnosed::*;
pub use fidelity::*;
pub use oracle::*;
pub use report::*;
pub use shadow::*;
pub use truth::*;

/// Default k of `--diagnose-every`: every 2nd replan (≈ 125 diagnosed replans per 1000-step
/// episode).
pub const DEFAULT_EVERY: usize = 2;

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
