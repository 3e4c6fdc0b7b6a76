//! Model-level tests: shapes of every preset's parts, loss values on tiny known inputs, the
//! free-bits floor, explicit LSTM state, sampling statistics and gradients w.r.t. actions.
//! Training and checkpoints are tested in their own files.

use burn::prelude::*;
use dropj_model_wm::config::{ArchConfig, MdnConfig};
use dropj_model_wm::mdn::{
    LstmState, MdnRnn, MixtureParams, mdn_loss, mixture_mean, sample_mixture,
};
use dropj_model_wm::model::{StepMode, WorldModel};
use dropj_model_wm::vae::{VaeOutput, vae_loss};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

fn dev() -> Device {
    Device::flex()
}

fn scalar(t: Tensor<1>) -> f32 {
    t.into_scalar::<f32>()
}

#[test]
fn vae_shapes_for_quick_cr_and_vae64() {
    for name in ["quick", "cr", "vae64"] {
        let arch = ArchConfig::preset(name).expect("preset");
        let m = WorldModel::new(&arch, &dev()).expect("model");
        let s = arch.vae.input_size_px;
        let x = Tensor::<4>::random([2, 3, s, s], burn::tensor::Distribution::Default, &dev());
        let out = m.vae.forward(x.clone());
        assert_eq!(out.recon.dims(), [2, 3, s, s], "{name}");
        assert_eq!(out.mu.dims(), [2, arch.vae.z_dim], "{name}");
        let (lo, hi) = (
            out.recon.clone().min().into_scalar::<f32>(),
            out.recon.max().into_scalar::<f32>(),
        );
        assert!(
            lo > 0.0 && hi < 1.0,
            "{name}: sigmoid output in (0,1), got {lo}..{hi}"
        );
    }
}

#[test]
fn cr_vae_has_the_papers_parameter_count() {
    let m = WorldModel::new(&ArchConfig::cr(), &dev()).expect("model");
    let n = m.vae.num_params();
    // 3.34 M in the reference (§3.1)
    assert!(
        (3_330_000..3_350_000).contains(&n),
        "CR VAE has {n} parameters"
    );
    let lstm = m.mdn.lstm_ih.num_params() + m.mdn.lstm_hh.num_params();
    assert_eq!(lstm, 4 * 256 * (35 + 256) + 2 * 4 * 256); // 300 k, two biases as PyTorch
    assert_eq!(m.mdn.head.num_params(), 256 * 480 + 480);
}

#[test]
fn vae_loss_values_and_free_bits_floor() {
    let d = dev();
    let x = Tensor::<4>::zeros([2, 3, 4, 4], &d);
    let recon = Tensor::<4>::full([2, 3, 4, 4], 0.5, &d);
    // μ = 0, log σ² = 0: KL = 0, floored at 16 nats
    let out = VaeOutput {
        recon,
        mu: Tensor::zeros([2, 32], &d),
        log_var: Tensor::zeros([2, 32], &d),
    };
    let l = vae_loss(&out, x.clone(), 16.0);
    assert!((scalar(l.recon_sse) - 0.25 * 48.0).abs() < 1e-5);
    assert!(scalar(l.kl).abs() < 1e-6);
    assert!((scalar(l.total) - (12.0 + 16.0)).abs() < 1e-4);
    // μ = 2 in all 32 dims: KL = ½·Σμ² = 64 > floor, so the floor does not bind
    let out = VaeOutput {
        recon: x.clone(),
        mu: Tensor::full([2, 32], 2.0, &d),
        log_var: Tensor::zeros([2, 32], &d),
    };
    let l = vae_loss(&out, x, 16.0);
    let total = scalar(l.total);
    assert!((total - 64.0).abs() < 1e-3, "{total}");
}

#[test]
fn mixture_nll_known_values_and_mask() {
    let d = dev();
    // one component N(0,1), target 0 → NLL = ½ ln 2π
    let p = MixtureParams::<4> {
        logmix: Tensor::zeros([1, 2, 3, 1], &d),
        mean: Tensor::zeros([1, 2, 3, 1], &d),
        logstd: Tensor::zeros([1, 2, 3, 1], &d),
    };
    let mask = Tensor::<2>::ones([1, 2], &d);
    let l = scalar(mdn_loss(&p, Tensor::zeros([1, 2, 3], &d), mask));
    assert!((l - 0.918_938_5).abs() < 1e-5, "{l}");
    // two equal components (log ½ each) give the same density
    let p2 = MixtureParams::<4> {
        logmix: Tensor::full([1, 2, 3, 2], (0.5f32).ln(), &d),
        mean: Tensor::zeros([1, 2, 3, 2], &d),
        logstd: Tensor::zeros([1, 2, 3, 2], &d),
    };
    let target = Tensor::<3>::from_data(
        TensorData::new(vec![0.0f32, 0.0, 0.0, 5.0, 5.0, 5.0], [1, 2, 3]),
        &d,
    );
    // the second step (target 5, NLL 13.4) is masked out
    let mask = Tensor::<2>::from_data(TensorData::new(vec![1.0f32, 0.0], [1, 2]), &d);
    let l = scalar(mdn_loss(&p2, target, mask));
    assert!((l - 0.918_938_5).abs() < 1e-5, "{l}");
}

#[test]
fn mixture_mean_sharpens_towards_the_heaviest_component() {
    let d = dev();
    let p = MixtureParams::<3> {
        logmix: Tensor::from_data(
            TensorData::new(vec![(0.6f32).ln(), (0.4f32).ln()], [1, 1, 2]),
            &d,
        ),
        mean: Tensor::from_data(TensorData::new(vec![1.0f32, -1.0], [1, 1, 2]), &d),
        logstd: Tensor::zeros([1, 1, 2], &d),
    };
    let m1: Vec<f32> = mixture_mean::<3, 2>(&p, 1.0)
        .try_into_vec_as::<f32>()
        .expect("vec");
    assert!((m1[0] - 0.2).abs() < 1e-5, "{m1:?}");
    let m01: Vec<f32> = mixture_mean::<3, 2>(&p, 0.1)
        .try_into_vec_as::<f32>()
        .expect("vec");
    // softmax(ln .6/.1, ln .4/.1) = .6^10/(.6^10+.4^10) = 0.9830
    assert!((m01[0] - (2.0 * 0.983_0 - 1.0)).abs() < 1e-3, "{m01:?}");
}

#[test]
fn sampling_matches_the_mixture_statistics() {
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let n = 20_000;
    // weights .25/.75 on means -2/+2, σ = 0.5 (log σ = ln .5)
    let lm = [(0.25f32).ln(), (0.75f32).ln()].repeat(n);
    let mu = [-2.0f32, 2.0].repeat(n);
    let ls = [(0.5f32).ln(), (0.5f32).ln()].repeat(n);
    let z = sample_mixture(&lm, &mu, &ls, 2, 1.0, &mut rng);
    let mean = z.iter().sum::<f32>() / n as f32;
    let frac_pos = z.iter().filter(|&&v| v > 0.0).count() as f32 / n as f32;
    assert!((mean - 1.0).abs() < 0.05, "mean {mean}");
    assert!((frac_pos - 0.75).abs() < 0.02, "{frac_pos}");
    // τ → 0 picks the heaviest component with no noise
    let z0 = sample_mixture(&lm[..2], &mu[..2], &ls[..2], 2, 1e-4, &mut rng);
    assert!((z0[0] - 2.0).abs() < 0.02, "{z0:?}");
}

#[test]
fn lstm_state_is_explicit_and_sequence_equals_steps() {
    let d = dev();
    let cfg = MdnConfig {
        z_dim: 4,
        action_dim: 3,
        hidden: 8,
        mixtures: 3,
        residual: false,
    };
    let m = MdnRnn::new(&cfg, &d);
    let z = Tensor::<3>::random([2, 5, 4], burn::tensor::Distribution::Normal(0.0, 1.0), &d);
    let a = Tensor::<3>::random([2, 5, 3], burn::tensor::Distribution::Default, &d);
    let (pseq, last) = m.forward_seq(z.clone(), a.clone(), LstmState::zeros(2, 8, &d));
    assert_eq!(pseq.mean.dims(), [2, 5, 4, 3]);
    let mut st = LstmState::zeros(2, 8, &d);
    let mut p_last = None;
    for t in 0..5 {
        let zt: Tensor<2> = z.clone().narrow(1, t, 1).squeeze_dim(1);
        let at: Tensor<2> = a.clone().narrow(1, t, 1).squeeze_dim(1);
        let (p, next) = m.step(zt, at, st);
        st = next;
        p_last = Some(p);
    }
    let diff = (st.h.clone() - last.h).abs().max().into_scalar::<f32>();
    assert!(diff < 1e-5, "h differs by {diff}");
    let seq_last: Tensor<3> = pseq.mean.narrow(1, 4, 1).squeeze_dim(1);
    let step_last = p_last.expect("ran").mean;
    assert!((seq_last - step_last).abs().max().into_scalar::<f32>() < 1e-5);
    // a different incoming state changes the output: the state is really used
    let other = LstmState {
        c: Tensor::ones([2, 8], &d),
        h: Tensor::ones([2, 8], &d),
    };
    let zt: Tensor<2> = z.narrow(1, 0, 1).squeeze_dim(1);
    let at: Tensor<2> = a.narrow(1, 0, 1).squeeze_dim(1);
    let (p0, _) = m.step(zt.clone(), at.clone(), LstmState::zeros(2, 8, &d));
    let (p1, _) = m.step(zt, at, other);
    assert!((p0.mean - p1.mean).abs().max().into_scalar::<f32>() > 1e-4);
}

#[test]
fn residual_head_adds_the_input_latent_to_every_mean() {
    let d = dev();
    let cfg = MdnConfig {
        z_dim: 4,
        action_dim: 3,
        hidden: 8,
        mixtures: 3,
        residual: false,
    };
    let plain = MdnRnn::new(&cfg, &d);
    let mut res = plain.clone();
    res.residual = true;
    let z = Tensor::<3>::random([2, 5, 4], burn::tensor::Distribution::Normal(0.0, 1.0), &d);
    let a = Tensor::<3>::random([2, 5, 3], burn::tensor::Distribution::Default, &d);
    let (pp, _) = plain.forward_seq(z.clone(), a.clone(), LstmState::zeros(2, 8, &d));
    let (pr, _) = res.forward_seq(z.clone(), a.clone(), LstmState::zeros(2, 8, &d));
    let want: Tensor<4> = pp.mean + z.clone().unsqueeze_dim::<4>(3);
    assert!((pr.mean - want).abs().max().into_scalar::<f32>() < 1e-5);
    // logmix and logstd are untouched, and one step agrees with the sequence
    assert!((pr.logstd - pp.logstd).abs().max().into_scalar::<f32>() < 1e-6);
    let z0: Tensor<2> = z.clone().narrow(1, 0, 1).squeeze_dim(1);
    let a0: Tensor<2> = a.narrow(1, 0, 1).squeeze_dim(1);
    let (ps, _) = res.step(z0.clone(), a0.clone(), LstmState::zeros(2, 8, &d));
    let (pq, _) = plain.step(z0.clone(), a0, LstmState::zeros(2, 8, &d));
    let want: Tensor<3> = pq.mean + z0.unsqueeze_dim::<3>(2);
    assert!((ps.mean - want).abs().max().into_scalar::<f32>() < 1e-5);
    assert!(!ArchConfig::quick().mdn.residual && !ArchConfig::cr().mdn.residual);
}

#[test]
fn gradient_with_respect_to_actions_exists_and_is_nonzero() {
    let d = dev().autodiff();
    let mut arch = ArchConfig::quick();
    arch.mdn.hidden = 16;
    let m = WorldModel::new(&arch, &d).expect("model");
    let states = vec![m.initial_state(vec![0.1; 32]); 3];
    let mut batch = m.batch_from_states(&states, &d).expect("batch");
    let actions = Tensor::<2>::from_data(
        TensorData::new(
            vec![0.2f32, 0.5, 0.0, -0.3, 1.0, 0.0, 0.0, 0.0, 0.8],
            [3, 3],
        ),
        &d,
    )
    .require_grad();
    for _ in 0..4 {
        batch = m.step_mean(batch, actions.clone(), 0.1);
    }
    let objective = batch.z.sum();
    let grads = objective.backward();
    let g = actions.grad(&grads).expect("actions get a gradient");
    let gv: Vec<f32> = g.try_into_vec_as::<f32>().expect("vec");
    assert_eq!(gv.len(), 9);
    assert!(gv.iter().all(|v| v.is_finite()));
    assert!(gv.iter().any(|v| v.abs() > 1e-6), "{gv:?}");
}

#[test]
fn host_states_round_trip_and_sampled_steps_are_reproducible() {
    let d = dev();
    let mut arch = ArchConfig::quick();
    arch.mdn.hidden = 16;
    let m = WorldModel::new(&arch, &d).expect("model");
    let s0 = m.initial_state(vec![0.3; 32]);
    assert_eq!(s0.to_vec().len(), 32 + 2 * 16);
    let run = |seed| {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let b = m
            .batch_from_states(std::slice::from_ref(&s0), &d)
            .expect("batch");
        let a = Tensor::<2>::from_data(TensorData::new(vec![0.0f32, 1.0, 0.0], [1, 3]), &d);
        let next = m.step(b, a, StepMode::Sample(1.0), &mut rng).expect("step");
        m.states_from_batch(next).expect("host")
    };
    assert_eq!(run(5), run(5));
    assert_ne!(run(5)[0].z, run(6)[0].z);
    assert!(
        m.batch_from_states(&[m.initial_state(vec![0.0; 3])], &d)
            .is_err()
    );
}
