//! The planner and controller against independent definitions, on tiny models (the `quick`
//! VAE with an LSTM of 16 units, freshly initialised): the host kernels equal burn's world
//! model; every candidate's score equals the original's loop (one candidate at a time, batch 1,
//! through burn's `step_mean` and the reward model's own `reward`); ties go to candidate 0;
//! s_H is never scored and s_0 is; (c, h) reset every 50 steps and otherwise follow the real
//! μ and the executed action; an episode's candidates depend on its track seed alone; misfit
//! models and bad observations are refused.

use burn::prelude::*;
use dropj_env::keyboard::scale_action;
use dropj_kernels::mdn::MdnNet;
use dropj_kernels::vae::VaeNet;
use dropj_model_reward::checkpoint::{InputFile, Manifest, RewardModel};
use dropj_model_reward::{PrefEnsemble, SparseClassifier};
use dropj_model_wm::config::ArchConfig;
use dropj_model_wm::frames::frames_to_tensor;
use dropj_model_wm::hostnet::{HostWorldModel, StepScratch};
use dropj_model_wm::mirror::{mdn_spec, vae_spec, write_params};
use dropj_model_wm::{WorldModel, WorldModelState};
use dropj_mpc_controller::MpcError;
use dropj_mpc_controller::candidates::{CandidateSampler, CandidateSet, EnvKind, H_PREFERENCE};
use dropj_mpc_controller::controller::{Controller, ControllerConfig, PlanMode, WorldModelCheck};
use dropj_mpc_controller::planner::{CemConfig, Planner, PlannerConfig, RewardScorer, Scorer};
use dropj_protocol::msg::CarAction;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const HASH: &str = "0123abcd";
const SHARPEN: f32 = 2.0;

/// Seeded weights, U(±1/√fan_in) per tensor (burn's own initialisation draws from a global
/// stream that parallel tests share, so it is not reproducible here).
fn seeded<M: burn::module::Module>(module: &mut M, slots: &[dropj_kernels::Slot], seed: u64) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mut flat = Vec::new();
    let mut bound = 1.0f32;
    for s in slots {
        if s.name.ends_with("weight") {
            let fan_in: usize = if s.shape.len() == 4 {
                s.shape[1..].iter().product()
            } else {
                s.shape[0]
            };
            bound = 1.0 / (fan_in.max(1) as f32).sqrt();
        }
        flat.extend((0..s.len()).map(|_| rng.random_range(-bound..bound)));
    }
    write_params(module, slots, &flat).expect("seeded weights");
}

fn tiny_wm() -> WorldModel {
    let mut arch = ArchConfig::quick();
    arch.mdn.hidden = 16;
    let mut wm = WorldModel::new(&arch, &Device::flex()).expect("tiny world model");
    let vslots = VaeNet::new(vae_spec(&wm.vae).expect("spec"))
        .expect("net")
        .slots()
        .to_vec();
    let mslots = MdnNet::new(mdn_spec(&wm.mdn).expect("spec"))
        .expect("net")
        .slots()
        .to_vec();
    seeded(&mut wm.vae, &vslots, 5);
    seeded(&mut wm.mdn, &mslots, 6);
    wm
}

fn input(wm: &WorldModel) -> usize {
    wm.z_dim() + 2 * wm.hidden() + 3
}

fn manifest(model: &RewardModel, wm_hash: Option<&str>) -> Manifest {
    let mut m = Manifest::new(model, 0, serde_json::json!({}));
    if let Some(h) = wm_hash {
        m.inputs.push(InputFile {
            role: "world-model".into(),
            path: "wm".into(),
            sha256: h.into(),
        });
    }
    m
}

fn random_state(wm: &WorldModel, rng: &mut ChaCha8Rng) -> WorldModelState {
    let mut v = |n: usize, s: f32| (0..n).map(|_| rng.random_range(-s..s)).collect::<Vec<_>>();
    WorldModelState {
        z: v(wm.z_dim(), 1.5),
        c: v(wm.hidden(), 1.0),
        h: v(wm.hidden(), 0.7),
    }
}

fn host<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.try_into_vec_as::<f32>().expect("host copy")
}

fn assert_close(what: &str, a: &[f32], b: &[f32], tol: f32) {
    assert_eq!(a.len(), b.len(), "{what}: lengths");
    for (i, (x, y)) in a.iter().zip(b).enumerate() {
        assert!(
            (x - y).abs() <= tol * 1f32.max(x.abs()).max(y.abs()),
            "{what}[{i}]: {x} vs {y}"
        );
    }
}

/// The paper's CR encoder is large enough that its layers split over the cores (positions
/// for the first ones, output channels for the last): on 2 threads it gives exactly the
/// 1-thread μ, and burn's.
#[test]
fn the_cr_encoder_split_over_two_cores_gives_the_one_core_mean_and_burns() {
    let dev = Device::flex();
    let mut wm = WorldModel::new(&ArchConfig::cr(), &dev).expect("cr world model");
    let vslots = VaeNet::new(vae_spec(&wm.vae).expect("spec"))
        .expect("net")
        .slots()
        .to_vec();
    seeded(&mut wm.vae, &vslots, 7);
    let net = HostWorldModel::from_burn(&wm).expect("host model");
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let frame: Vec<u8> = (0..84 * 84 * 3).map(|_| rng.random()).collect();
    let on = |threads: usize| {
        rayon::ThreadPoolBuilder::new()
            .num_threads(threads)
            .build()
            .expect("pool")
            .install(|| net.encode_mu(&frame).expect("encode"))
    };
    let (one, two) = (on(1), on(2));
    assert_eq!(one, two, "the split changes no sum");
    let theirs = wm
        .encode_mu(frames_to_tensor(&[&frame], 84, &dev))
        .expect("burn encode");
    assert_close("μ", &two, &theirs, 1e-4);
}

#[test]
fn the_host_kernels_compute_burns_encoder_mean_and_dream_step() {
    let wm = tiny_wm();
    let net = HostWorldModel::from_burn(&wm).expect("host model");
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let frame: Vec<u8> = (0..84 * 84 * 3).map(|_| rng.random()).collect();
    let ours = net.encode_mu(&frame).expect("encode");
    let theirs = wm
        .encode_mu(frames_to_tensor(&[&frame], 84, &Device::flex()))
        .expect("burn encode");
    assert_close("μ", &ours, &theirs, 1e-4);
    assert!(matches!(
        net.encode_mu(&frame[3..]),
        Err(dropj_model_wm::hostnet::HostNetError::Frame(_))
    ));

    let b = 4;
    let states: Vec<_> = (0..b).map(|_| random_state(&wm, &mut rng)).collect();
    let acts: Vec<f32> = (0..b * 3).map(|_| rng.random_range(-0.01..0.01)).collect();
    let dev = Device::flex();
    let batch = wm.batch_from_states(&states, &dev).expect("batch");
    let at = Tensor::from_data(TensorData::new(acts.clone(), [b, 3]), &dev);
    let next = wm.step_mean(batch, at, 0.1);
    let (d, m) = (wm.z_dim(), wm.hidden());
    let cat = |f: fn(&WorldModelState) -> &Vec<f32>| -> Vec<f32> {
        states.iter().flat_map(|s| f(s).clone()).collect()
    };
    let (z, c, h) = (cat(|s| &s.z), cat(|s| &s.c), cat(|s| &s.h));
    let (mut z2, mut c2, mut h2) = (vec![0.0; b * d], vec![0.0; b * m], vec![0.0; b * m]);
    net.step_mean(
        b,
        &z,
        &acts,
        &c,
        &h,
        0.1,
        &mut z2,
        &mut c2,
        &mut h2,
        &mut StepScratch::default(),
    );
    assert_close("z'", &z2, &host(next.z), 1e-4);
    assert_close("c'", &c2, &host(next.lstm.c), 1e-4);
    assert_close("h'", &h2, &host(next.lstm.h), 1e-4);
}

/// The original's scoring, one candidate at a time with batch 1, through burn.
fn reference_scores(
    wm: &WorldModel,
    state: &WorldModelState,
    cands: &CandidateSet,
    reward: &RewardModel,
) -> Vec<f32> {
    let dev = Device::flex();
    cands
        .seqs
        .iter()
        .map(|seq| {
            let mut s = state.clone();
            let mut total = 0f64;
            for a in seq {
                let mut row = s.to_vec();
                let r = match reward {
                    RewardModel::Preference(p) => {
                        let sa = scale_action(a);
                        row.extend([sa.steer, sa.gas, sa.brake]);
                        p.reward(&row).expect("reward")[0]
                    }
                    RewardModel::Sparse(m) => {
                        row.extend([a.steer, a.gas, a.brake]);
                        m.class_reward(&row).expect("reward")[0]
                    }
                };
                total += f64::from(r);
                let batch = wm.batch_from_states(&[s], &dev).expect("batch");
                let at =
                    Tensor::from_data(TensorData::new(vec![a.steer, a.gas, a.brake], [1, 3]), &dev);
                s = wm
                    .states_from_batch(wm.step_mean(batch, at, 0.1))
                    .expect("states")
                    .remove(0);
            }
            total as f32
        })
        .collect()
}

#[test]
fn batched_scores_equal_the_one_candidate_at_a_time_loop() {
    let wm = tiny_wm();
    let reward = RewardModel::Preference(PrefEnsemble::new(input(&wm), 3));
    let mut planner = Planner::new(
        HostWorldModel::from_burn(&wm).expect("host"),
        PlannerConfig::default(),
    );
    let scorer = RewardScorer::new(reward.clone());
    let mut sampler = CandidateSampler::new(EnvKind::Cr, H_PREFERENCE, 9).expect("sampler");
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    for _ in 0..3 {
        let state = random_state(&wm, &mut rng);
        let cands = sampler.sample();
        let plan = planner.plan(&state, &cands, &scorer).expect("plan");
        let want = reference_scores(&wm, &state, &cands, &reward);
        assert_close("scores", &plan.scores, &want, 2e-4);
        let best = (0..want.len()).fold(0, |b, i| if want[i] > want[b] { i } else { b });
        assert_eq!(plan.best, best, "{:?}", plan.scores);
        assert_eq!(plan.actions, cands.seqs[best]);
        assert_eq!(plan.latents.len(), H_PREFERENCE + 1);
        assert_eq!(plan.latents[0], state.z);
        assert!(
            plan.rows < 15 * H_PREFERENCE,
            "shared prefixes are scored once"
        );
        // Rows are the distinct action prefixes of lengths 1..=H; the stepped rows those of
        // lengths 1..H, and the winner's step to z_H.
        let prefixes = |t: usize| {
            let mut seen: Vec<&[CarAction]> = Vec::new();
            for q in &cands.seqs {
                if !seen.contains(&&q[..t]) {
                    seen.push(&q[..t]);
                }
            }
            seen.len()
        };
        let scored: usize = (1..=H_PREFERENCE).map(prefixes).sum();
        assert_eq!(plan.rows, scored);
        assert_eq!(plan.stepped, scored - prefixes(H_PREFERENCE) + 1);
    }
}

#[test]
fn the_host_models_multiply_adds_follow_its_shapes() {
    let wm = tiny_wm();
    let net = HostWorldModel::from_burn(&wm).expect("host");
    // quick: 8-16-32-64-128 channels, k 4, strides 2-2-2-1-1 on 84² → 41², 19², 8², 5², 2².
    let convs = [
        (3, 8, 41),
        (8, 16, 19),
        (16, 32, 8),
        (32, 64, 5),
        (64, 128, 2),
    ];
    let want: usize = convs
        .iter()
        .map(|&(c_in, c_out, side)| c_out * c_in * 16 * side * side)
        .sum::<usize>()
        + 128 * 2 * 2 * wm.z_dim();
    assert_eq!(net.encode_macs(), want as u64);
    let (d, m) = (wm.z_dim(), wm.hidden());
    // The gates, then the head's 5 logits and 5 means per latent (not its log σ).
    assert_eq!(
        net.step_macs(),
        ((d + 3 + m) * 4 * m + m * 2 * 5 * d) as u64
    );
}

/// `n` random states of `dim` values in ±`spread` (seeded), actions steering from −0.5 to 0.5
/// at gas 0.2 and `brake`, and the reward rows `[s, scale(a)]` a scorer makes of them.
fn scorer_rows(
    dim: usize,
    n: usize,
    seed: u64,
    spread: f32,
    brake: f32,
) -> (Vec<f32>, Vec<CarAction>, Vec<f32>) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let states: Vec<f32> = (0..n * dim)
        .map(|_| rng.random_range(-spread..spread))
        .collect();
    let actions: Vec<CarAction> = (0..n)
        .map(|i| CarAction {
            steer: i as f32 / (n - 1).max(1) as f32 - 0.5,
            gas: 0.2,
            brake,
        })
        .collect();
    let mut rows = Vec::new();
    for (s, a) in states.chunks_exact(dim).zip(&actions) {
        rows.extend_from_slice(s);
        let a = scale_action(a);
        rows.extend_from_slice(&[a.steer, a.gas, a.brake]);
    }
    (states, actions, rows)
}

#[test]
fn pessimism_scores_the_ensemble_mean_less_kappa_standard_deviations() {
    let (dim, n) = (6, 5);
    let ens = PrefEnsemble::new(dim + 3, 3);
    let (states, actions, rows) = scorer_rows(dim, n, 4, 0.01, 0.0);
    let members: Vec<Vec<f32>> = (0..3)
        .map(|i| ens.spec().forward(ens.member(i), &rows, n, false).0)
        .collect();
    let model = RewardModel::Preference(ens);
    let mean = RewardScorer::new(model.clone())
        .rewards(&states, dim, &actions)
        .expect("mean");
    let lcb = RewardScorer::new(model)
        .with_pessimism(2.0)
        .rewards(&states, dim, &actions)
        .expect("lcb");
    let mut spread = 0f32;
    for j in 0..n {
        let m = members.iter().map(|r| r[j]).sum::<f32>() / 3.0;
        let var = members.iter().map(|r| (r[j] - m).powi(2)).sum::<f32>() / 3.0;
        assert!((mean[j] - m).abs() < 1e-5, "{} vs {m}", mean[j]);
        assert!(
            (lcb[j] - (m - 2.0 * var.sqrt())).abs() < 1e-4,
            "{} vs {}",
            lcb[j],
            m - 2.0 * var.sqrt()
        );
        spread += var.sqrt();
    }
    assert!(
        spread > 1e-3,
        "fresh members disagree, so the bound is below the mean"
    );
}

/// An ensemble of rules of the action alone, one per member; the rewards are their mean.
struct Members(Vec<fn(&CarAction) -> f32>);

impl Scorer for Members {
    fn rewards(&self, _: &[f32], _: usize, actions: &[CarAction]) -> Result<Vec<f32>, MpcError> {
        let k = self.0.len() as f32;
        Ok(actions
            .iter()
            .map(|a| self.0.iter().map(|m| m(a)).sum::<f32>() / k)
            .collect())
    }

    fn rewards_by_member(
        &self,
        states: &[f32],
        sd: usize,
        actions: &[CarAction],
    ) -> Result<(Vec<f32>, Vec<f32>, usize), MpcError> {
        let each = self.0.iter().flat_map(|m| actions.iter().map(m)).collect();
        Ok((self.rewards(states, sd, actions)?, each, self.0.len()))
    }

    fn name(&self) -> &str {
        "members"
    }
}

#[test]
fn the_agreement_rule_keeps_the_first_candidate_unless_every_member_prefers_the_winner() {
    let wm = tiny_wm();
    let net = HostWorldModel::from_burn(&wm).expect("host");
    let mut sampler = CandidateSampler::new(EnvKind::Cr, H_PREFERENCE, 3).expect("sampler");
    let state = random_state(&wm, &mut ChaCha8Rng::seed_from_u64(9));
    let cands = sampler.sample();
    let agreeing = PlannerConfig {
        tie_agreement: true,
        ..PlannerConfig::default()
    };
    let right: fn(&CarAction) -> f32 = |a| a.steer;
    let less_right: fn(&CarAction) -> f32 = |a| -0.25 * a.steer;
    // Both members pay steering right: a right-hand candidate wins, as under the mean alone.
    let both = Members(vec![right, right]);
    let mean = Planner::new(net.clone(), PlannerConfig::default())
        .plan(&state, &cands, &both)
        .expect("mean");
    assert!(mean.member_scores.is_empty(), "kept only for the rule");
    let plan = Planner::new(net.clone(), agreeing)
        .plan(&state, &cands, &both)
        .expect("agreed");
    assert!(mean.best != 0 && mean.actions[0].steer > 0.0);
    assert_eq!(plan.best, mean.best);
    assert_eq!(
        plan.scores, mean.scores,
        "the rule changes the pick, not the scores"
    );
    // Each member's score of each candidate: its rule summed over the candidate's actions.
    for (m, rule) in both.0.iter().enumerate() {
        let want: Vec<f32> = cands
            .seqs
            .iter()
            .map(|q| q.iter().map(rule).sum())
            .collect();
        assert_close("member scores", &plan.member_scores[m], &want, 1e-4);
    }
    // One member pays a little for steering left: the mean still goes right, that member not.
    let split = Members(vec![right, less_right]);
    let mean = Planner::new(net.clone(), PlannerConfig::default())
        .plan(&state, &cands, &split)
        .expect("mean");
    assert!(mean.best != 0 && mean.actions[0].steer > 0.0);
    let plan = Planner::new(net, agreeing)
        .plan(&state, &cands, &split)
        .expect("split");
    assert_eq!(plan.best, 0, "one member disagrees: the first candidate");
    assert_eq!(plan.actions, cands.seqs[0]);
}

#[test]
fn a_brake_margin_keeps_the_car_rolling_unless_braking_clearly_scores_higher() {
    let wm = tiny_wm();
    let net = HostWorldModel::from_burn(&wm).expect("host");
    let mut sampler = CandidateSampler::new(EnvKind::Cr, H_PREFERENCE, 5).expect("sampler");
    let state = random_state(&wm, &mut ChaCha8Rng::seed_from_u64(2));
    let cands = sampler.sample();
    // Braking pays 0.01 a step (0.15 over the horizon at most): a crawl by small margins.
    let likes_brakes = Members(vec![|a| 0.01 * f32::from(a.brake > 0.0)]);
    let plan = |margin: f32| {
        let cfg = PlannerConfig {
            brake_margin: margin,
            ..PlannerConfig::default()
        };
        Planner::new(net.clone(), cfg)
            .plan(&state, &cands, &likes_brakes)
            .expect("plan")
    };
    assert!(
        plan(0.0).actions[0].brake > 0.0,
        "no margin: the braking candidate"
    );
    let rolling = plan(0.5);
    assert_eq!(
        rolling.actions[0].brake, 0.0,
        "within the margin: one that does not brake"
    );
    assert_eq!(rolling.best, 0, "the first of the best that do not brake");
    assert!(
        plan(0.001).actions[0].brake > 0.0,
        "beyond a small margin, braking wins"
    );
}

#[test]
fn reward_scorers_give_each_members_rewards_beside_the_pessimistic_mean() {
    let (dim, n) = (6, 5);
    let ens = PrefEnsemble::new(dim + 3, 3);
    let (states, actions, rows) = scorer_rows(dim, n, 5, 1.0, 0.1);
    let scorer = RewardScorer::new(RewardModel::Preference(ens.clone())).with_pessimism(1.0);
    let (r, each, k) = scorer
        .rewards_by_member(&states, dim, &actions)
        .expect("by member");
    assert_eq!(k, 3);
    assert_eq!(r, scorer.rewards(&states, dim, &actions).expect("rewards"));
    for m in 0..3 {
        let want = ens.spec().forward(ens.member(m), &rows, n, false).0;
        assert_close("member", &each[m * n..(m + 1) * n], &want, 1e-5);
    }
}

#[test]
fn sparse_models_score_class_rewards_of_raw_actions_over_h_25() {
    let wm = tiny_wm();
    // A fresh classifier gives one class everywhere; sharper weights make the class depend on
    // the row, so candidates score differently.
    let fresh = SparseClassifier::new(input(&wm), 4);
    let sharp: Vec<f32> = fresh.params().iter().map(|v| v * SHARPEN).collect();
    let sparse = SparseClassifier::from_params(input(&wm), 4, sharp).expect("classifier");
    let reward = RewardModel::Sparse(sparse);
    let mut planner = Planner::new(
        HostWorldModel::from_burn(&wm).expect("host"),
        PlannerConfig::default(),
    );
    let scorer = RewardScorer::new(reward.clone());
    let mut sampler = CandidateSampler::new(EnvKind::Cr, 25, 4).expect("sampler");
    // Every state's scores must equal the reference's; the states are drawn until one gives
    // candidates that score differently (a random tiny model often gives one class everywhere).
    let mut distinct_seen = Vec::new();
    for seed in 3..43 {
        let state = random_state(&wm, &mut ChaCha8Rng::seed_from_u64(seed));
        let cands = sampler.sample();
        let plan = planner.plan(&state, &cands, &scorer).expect("plan");
        let want = reference_scores(&wm, &state, &cands, &reward);
        // Class rewards are −1, 0 or 10: a sum of 25 of them is exact.
        assert_eq!(plan.scores, want);
        let distinct: std::collections::BTreeSet<i64> = want.iter().map(|&v| v as i64).collect();
        if distinct.len() >= 2 {
            let best = (0..want.len()).fold(0, |b, i| if want[i] > want[b] { i } else { b });
            assert_eq!(plan.best, best);
            return;
        }
        distinct_seen.push(want[0]);
    }
    panic!("no state among 40 gave candidates that score differently: {distinct_seen:?}");
}

/// Records the rows it is asked to score and scores each by a fixed rule.
struct Recorder {
    rows: std::sync::Mutex<Vec<(Vec<f32>, CarAction)>>,
    rule: fn(&[f32], &CarAction) -> f32,
}

impl Recorder {
    fn new(rule: fn(&[f32], &CarAction) -> f32) -> Recorder {
        Recorder {
            rows: std::sync::Mutex::new(Vec::new()),
            rule,
        }
    }

    fn rows(&self) -> Vec<(Vec<f32>, CarAction)> {
        self.rows.lock().expect("rows").clone()
    }
}

impl Scorer for Recorder {
    fn rewards(
        &self,
        states: &[f32],
        sd: usize,
        actions: &[CarAction],
    ) -> Result<Vec<f32>, MpcError> {
        let mut out = Vec::new();
        let mut rows = self.rows.lock().expect("rows");
        for (s, a) in states.chunks_exact(sd).zip(actions) {
            rows.push((s.to_vec(), *a));
            out.push((self.rule)(s, a));
        }
        Ok(out)
    }
    fn name(&self) -> &str {
        "recorder"
    }
}

#[test]
fn ties_go_to_the_first_candidate_and_s_h_is_never_scored() {
    let wm = tiny_wm();
    let mut planner = Planner::new(
        HostWorldModel::from_burn(&wm).expect("host"),
        PlannerConfig::default(),
    );
    let mut sampler = CandidateSampler::new(EnvKind::Cr, H_PREFERENCE, 1).expect("sampler");
    let state = random_state(&wm, &mut ChaCha8Rng::seed_from_u64(4));
    let cands = sampler.sample();
    let flat = Recorder::new(|_, _| 0.5);
    let plan = planner.plan(&state, &cands, &flat).expect("plan");
    assert_eq!(
        plan.best, 0,
        "all equal: the first candidate, [0, 0.2, 0] held"
    );
    assert_eq!(
        plan.actions[0],
        CarAction {
            steer: 0.0,
            gas: 0.2,
            brake: 0.0
        }
    );
    assert!(
        plan.scores.iter().all(|&s| (s - 7.5).abs() < 1e-5),
        "15 rows of 0.5 each"
    );

    // Exactly the distinct action prefixes of lengths 1..=H are scored: the real state with
    // every distinct first action, never a state after the last action.
    let mut prefixes = std::collections::BTreeSet::new();
    for seq in &cands.seqs {
        for t in 1..=H_PREFERENCE {
            prefixes.insert(format!("{:?}", &seq[..t]));
        }
    }
    assert_eq!(flat.rows().len(), prefixes.len());
    assert_eq!(plan.rows, prefixes.len());
    let s0 = state.to_vec();
    let firsts: std::collections::BTreeSet<String> =
        cands.seqs.iter().map(|q| format!("{:?}", q[0])).collect();
    let at_s0 = flat.rows().iter().filter(|(s, _)| *s == s0).count();
    assert_eq!(
        at_s0,
        firsts.len(),
        "s_0 is scored once per distinct first action"
    );
    let z_h = plan.latents.last().expect("z_H");
    assert!(
        flat.rows()
            .iter()
            .all(|(s, _)| &s[..wm.z_dim()] != z_h.as_slice()),
        "s_H is never scored"
    );

    // A rule that prefers steering right picks the first candidate that steers right longest.
    let right = Recorder::new(|_, a| a.steer);
    let plan = planner.plan(&state, &cands, &right).expect("plan");
    assert_eq!(
        plan.best, 2,
        "[1, 0.1, 0] held ties with [1, 0.2, 0] held and comes first"
    );
}

fn controller(wm: &WorldModel, cfg: ControllerConfig) -> Controller {
    let reward = RewardModel::Preference(PrefEnsemble::new(input(wm), 1));
    let man = manifest(&reward, Some(HASH));
    Controller::new(wm, HASH, reward, &man, cfg).expect("controller")
}

/// The reference (c, h) advance: one deterministic LSTM step of the host model from (z, a),
/// τ = 0.1 as the controller's default.
fn lstm_step(
    net: &HostWorldModel,
    c: &[f32],
    h: &[f32],
    z0: &[f32],
    a0: &CarAction,
) -> (Vec<f32>, Vec<f32>) {
    let (d, m) = (net.z_dim(), net.hidden());
    let (mut z1, mut c1, mut h1) = (vec![0.0; d], vec![0.0; m], vec![0.0; m]);
    net.step_mean(
        1,
        z0,
        &[a0.steer, a0.gas, a0.brake],
        c,
        h,
        0.1,
        &mut z1,
        &mut c1,
        &mut h1,
        &mut StepScratch::default(),
    );
    (c1, h1)
}

#[test]
fn the_lstm_state_resets_every_50_steps_and_follows_the_real_mu_and_action() {
    let wm = tiny_wm();
    let net = HostWorldModel::from_burn(&wm).expect("host");
    let mut ctl = controller(&wm, ControllerConfig::default());
    assert_eq!(ctl.world_model_check(), &WorldModelCheck::Verified);
    let mut rng = ChaCha8Rng::seed_from_u64(6);
    let (d, m) = (wm.z_dim(), wm.hidden());
    let (mut c, mut h) = (vec![0f32; m], vec![0f32; m]);
    let mut prev: Option<(Vec<f32>, CarAction)> = None;
    for t in 0..105 {
        let mu: Vec<f32> = (0..d).map(|_| rng.random_range(-0.01..0.01)).collect();
        // The reference: reset at t % 50 == 0, else advance with the last μ and action.
        if t % 50 == 0 {
            c.fill(0.0);
            h.fill(0.0);
        } else if let Some((z0, a0)) = prev.take() {
            (c, h) = lstm_step(&net, &c, &h, &z0, &a0);
        }
        let a = ctl.step_mu(&mu).expect("step");
        let s = ctl.state().expect("state");
        assert_eq!((&s.c, &s.h), (&c, &h), "t = {t}");
        assert_eq!(s.c.iter().all(|&v| v == 0.0), t % 50 == 0, "t = {t}");
        prev = Some((mu, a));
    }
    let st = ctl.stats();
    assert_eq!(
        (st.steps, st.resets, st.replans),
        (105, 3, 27),
        "replans at t % 4 == 0"
    );
    // The executed action replaces the planned one in the next advance.
    ctl.reset();
    assert_eq!(ctl.t(), 0);
}

#[test]
fn a_warm_start_replays_the_last_w_observations_into_the_reset_state() {
    let wm = tiny_wm();
    let net = HostWorldModel::from_burn(&wm).expect("host");
    let (w, every) = (5, 20);
    let cfg = ControllerConfig {
        warm_start: w,
        reset_every: every,
        ..ControllerConfig::default()
    };
    let mut ctl = controller(&wm, cfg);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let (d, m) = (wm.z_dim(), wm.hidden());
    let (mut c, mut h) = (vec![0f32; m], vec![0f32; m]);
    let mut seen: Vec<(Vec<f32>, CarAction)> = Vec::new();
    for t in 0..45 {
        let mu: Vec<f32> = (0..d).map(|_| rng.random_range(-0.01..0.01)).collect();
        if t % every == 0 {
            // The reference: from zero over the last W (μ, a) the episode observed.
            (c, h) = (vec![0f32; m], vec![0f32; m]);
            for (z0, a0) in &seen[seen.len().saturating_sub(w)..] {
                (c, h) = lstm_step(&net, &c, &h, z0, a0);
            }
        } else if let Some((z0, a0)) = seen.last() {
            (c, h) = lstm_step(&net, &c, &h, z0, a0);
        }
        let a = ctl.step_mu(&mu).expect("step");
        let s = ctl.state().expect("state");
        assert_eq!((&s.c, &s.h), (&c, &h), "t = {t}");
        if t == every {
            assert!(
                s.h.iter().any(|&v| v != 0.0),
                "a warm reset is not the zero state"
            );
        }
        seen.push((mu, a));
    }
    // A new episode forgets the last one: its first state is zero.
    ctl.reset();
    ctl.step_mu(&vec![0.5; d]).expect("step");
    assert!(ctl.state().expect("state").h.iter().all(|&v| v == 0.0));
}

#[test]
fn stepping_on_frames_equals_stepping_on_their_mu_refusals_included() {
    // `step` on a frame: the same actions and (c, h) as `step_mu` on the frame's μ (with a
    // reset every 7 steps and a warm start of 3), and a refused frame leaves (c, h) as a
    // refused μ does.
    let wm = tiny_wm();
    let net = HostWorldModel::from_burn(&wm).expect("host");
    let cfg = ControllerConfig {
        reset_every: 7,
        warm_start: 3,
        ..ControllerConfig::default()
    };
    let (mut on_frames, mut on_mu) = (controller(&wm, cfg.clone()), controller(&wm, cfg));
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let px = net.size_px() * net.size_px() * 3;
    for t in 0..30 {
        if t == 11 || t == 12 {
            on_frames.step(&[0u8; 10]).expect_err("short frame");
            on_mu.step_mu(&[0.0; 3]).expect_err("short μ");
            continue;
        }
        let frame: Vec<u8> = (0..px).map(|_| rng.random()).collect();
        let mu = net.encode_mu(&frame).expect("encode");
        let a = on_frames.step(&frame).expect("frame step");
        let b = on_mu.step_mu(&mu).expect("μ step");
        assert_eq!(a, b, "t = {t}");
        let (sa, sb) = (on_frames.state().expect("a"), on_mu.state().expect("b"));
        assert_eq!((&sa.z, &sa.c, &sa.h), (&sb.z, &sb.c, &sb.h), "t = {t}");
    }
    let (sa, sb) = (on_frames.stats(), on_mu.stats());
    assert_eq!(
        (sa.steps, sa.refused, sa.resets),
        (sb.steps, sb.refused, sb.resets)
    );
    assert_eq!((sa.steps, sa.refused, sa.resets), (30, 2, 5));
}

#[test]
fn executed_actions_come_from_the_plan_r_at_a_time_or_every_step() {
    let wm = tiny_wm();
    let mut ctl = controller(&wm, ControllerConfig::default());
    let mu = vec![0.1; wm.z_dim()];
    let mut got = Vec::new();
    for _ in 0..4 {
        got.push(ctl.step_mu(&mu).expect("step"));
    }
    let plan = ctl.last_plan().expect("plan");
    assert_eq!(got, plan.actions[..4].to_vec());
    assert_eq!(plan.scores.len(), 15);
    assert_eq!(ctl.horizon(), H_PREFERENCE);

    let cfg = ControllerConfig {
        replan_every: 1,
        ..ControllerConfig::default()
    };
    let mut every = controller(&wm, cfg);
    for _ in 0..6 {
        every.step_mu(&mu).expect("step");
    }
    assert_eq!(every.stats().replans, 6);

    let cfg = ControllerConfig {
        mode: PlanMode::Cem(CemConfig::default()),
        ..ControllerConfig::default()
    };
    let mut cem = controller(&wm, cfg);
    let a = cem.step_mu(&mu).expect("cem step");
    assert!((-1.0..=1.0).contains(&a.steer) && (0.0..=1.0).contains(&a.gas));
    assert_eq!(cem.last_plan().expect("plan").actions.len(), H_PREFERENCE);
}

/// The plans of 12 steps on track `track` after `reset_episode`: every replan's scores and
/// executed action.
fn episode_plans(ctl: &mut Controller, track: u64, mu: &[f32]) -> Vec<(Vec<f32>, CarAction)> {
    ctl.reset_episode(track);
    (0..12)
        .map(|_| {
            let a = ctl.step_mu(mu).expect("step");
            (ctl.last_plan().expect("plan").scores.clone(), a)
        })
        .collect()
}

#[test]
fn an_episodes_plans_depend_on_its_track_and_not_on_the_episodes_before_it() {
    let wm = tiny_wm();
    let mu = vec![0.1; wm.z_dim()];
    for mode in [PlanMode::Paper, PlanMode::Cem(CemConfig::default())] {
        let cfg = ControllerConfig {
            replan_every: 1,
            mode,
            ..ControllerConfig::default()
        };
        let mut after_others = controller(&wm, cfg.clone());
        episode_plans(&mut after_others, 0, &mu);
        episode_plans(&mut after_others, 3, &mu);
        let seven_after = episode_plans(&mut after_others, 7, &mu);
        let mut alone = controller(&wm, cfg.clone());
        let seven_alone = episode_plans(&mut alone, 7, &mu);
        assert_eq!(
            seven_after, seven_alone,
            "{mode:?}: track 7 after 0 and 3, and alone"
        );
        let mut other = controller(&wm, cfg);
        let eight = episode_plans(&mut other, 8, &mu);
        assert_ne!(
            eight, seven_alone,
            "{mode:?}: track 8 draws other candidates"
        );
    }
}

#[test]
fn misfit_models_and_bad_observations_are_refused() {
    let wm = tiny_wm();
    let wrong = RewardModel::Preference(PrefEnsemble::new(input(&wm) + 1, 1));
    let e = Controller::new(
        &wm,
        HASH,
        wrong.clone(),
        &manifest(&wrong, Some(HASH)),
        ControllerConfig::default(),
    )
    .expect_err("input size");
    assert!(matches!(e, MpcError::InputSize { .. }), "{e}");
    assert!(e.to_string().contains("z 32 + c 16 + h 16 + 3"), "{e}");

    let reward = RewardModel::Preference(PrefEnsemble::new(input(&wm), 1));
    let other = manifest(&reward, Some("ffff"));
    let e = Controller::new(
        &wm,
        HASH,
        reward.clone(),
        &other,
        ControllerConfig::default(),
    )
    .expect_err("hash");
    assert!(matches!(e, MpcError::WorldModelHash { .. }), "{e}");
    assert!(
        e.to_string().contains("ffff") && e.to_string().contains(HASH),
        "{e}"
    );
    let allowed = ControllerConfig {
        allow_wm_mismatch: true,
        ..ControllerConfig::default()
    };
    let ctl = Controller::new(&wm, HASH, reward.clone(), &other, allowed).expect("allowed");
    assert!(matches!(
        ctl.world_model_check(),
        WorldModelCheck::Overridden { .. }
    ));
    let ctl = Controller::new(
        &wm,
        HASH,
        reward.clone(),
        &manifest(&reward, None),
        ControllerConfig::default(),
    )
    .expect("unrecorded");
    assert_eq!(ctl.world_model_check(), &WorldModelCheck::Unrecorded);

    let mut ctl = controller(&wm, ControllerConfig::default());
    let mut mu = vec![0.0; wm.z_dim()];
    ctl.step_mu(&mu).expect("good");
    mu[3] = f32::NAN;
    let e = ctl.step_mu(&mu).expect_err("NaN");
    assert!(matches!(e, MpcError::NonFinite { index: 3, .. }), "{e}");
    let e = ctl.step(&[0u8; 10]).expect_err("short frame");
    assert!(matches!(e, MpcError::Frame(_)), "{e}");
    assert_eq!((ctl.stats().steps, ctl.stats().refused), (3, 2));
    assert!(
        ctl.step(&vec![128u8; 84 * 84 * 3]).is_ok(),
        "continues after refusals"
    );
    let cfg = ControllerConfig {
        replan_every: 16,
        ..ControllerConfig::default()
    };
    let r = RewardModel::Preference(PrefEnsemble::new(input(&wm), 1));
    assert!(Controller::new(&wm, HASH, r.clone(), &manifest(&r, Some(HASH)), cfg).is_err());
}
