//! The MDN-RNN: an LSTM over `[z_t, a_t]` with its cell and hidden state passed explicitly in
//! and out, and a factorised Gaussian-mixture head over z_{t+1}; its masked NLL loss; the two
//! ways to take a dream step (deterministic sharpened mixture mean, and sampling at τ).
//!
//! The LSTM is written out (one input projection for the whole sequence, one hidden matmul per
//! step) so the state stays an explicit value and the same code serves training (sequences),
//! dreaming (one step, batched) and gradients through actions (ReQueST). Gate order is
//! PyTorch's (i, f, g, o). Head layout as the original: output index = d·3K + k, split per
//! latent dimension into logmix[K] | mean[K] | logstd[K]. Sampling happens on the host with a
//! seeded ChaCha RNG so dream play is reproducible; nothing here knows about frames.

use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;
use burn::tensor::activation::{log_softmax, sigmoid, softmax, tanh};
use rand::Rng;

use crate::config::MdnConfig;

/// The MDN-RNN module.
#[derive(Module, Debug)]
pub struct MdnRnn {
    /// Input → 4 gates (with bias b_ih).
    pub lstm_ih: Linear,
    /// Hidden → 4 gates (with bias b_hh).
    pub lstm_hh: Linear,
    /// Hidden → d·3K mixture parameters.
    pub head: Linear,
    /// Latent dimension d.
    #[module(skip)]
    pub z_dim: usize,
    /// LSTM units m.
    #[module(skip)]
    pub hidden: usize,
    /// Mixtures K.
    #[module(skip)]
    pub mixtures: usize,
    /// Means are `z_t + Δ_k` (see [`MdnConfig::residual`]).
    #[module(skip)]
    pub residual: bool,
}

/// LSTM state as tensors, each [B, m].
#[derive(Clone, Debug)]
pub struct LstmState {
    /// Cell state c.
    pub c: Tensor<2>,
    /// Hidden state h.
    pub h: Tensor<2>,
}

impl LstmState {
    /// All-zero state for `batch` sequences (the state before the first input).
    pub fn zeros(batch: usize, hidden: usize, device: &Device) -> LstmState {
        LstmState {
            c: Tensor::zeros([batch, hidden], device),
            h: Tensor::zeros([batch, hidden], device),
        }
    }
}

/// Mixture parameters, each [.., d, K]; `logmix` is normalised (log-softmax over K).
#[derive(Clone, Debug)]
pub struct MixtureParams<const D: usize> {
    /// log π_k.
    pub logmix: Tensor<D>,
    /// μ_k.
    pub mean: Tensor<D>,
    /// log σ_k.
    pub logstd: Tensor<D>,
}

const HALF_LN_2PI: f32 = 0.918_938_5;

impl MdnRnn {
    /// Builds a freshly initialised MDN-RNN.
    pub fn new(cfg: &MdnConfig, device: &Device) -> MdnRnn {
        let input = cfg.z_dim + cfg.action_dim;
        MdnRnn {
            lstm_ih: LinearConfig::new(input, 4 * cfg.hidden).init(device),
            lstm_hh: LinearConfig::new(cfg.hidden, 4 * cfg.hidden).init(device),
            head: LinearConfig::new(cfg.hidden, cfg.z_dim * 3 * cfg.mixtures).init(device),
            z_dim: cfg.z_dim,
            hidden: cfg.hidden,
            mixtures: cfg.mixtures,
            residual: cfg.residual,
        }
    }

    fn cell(&self, gates_x: Tensor<2>, state: LstmState) -> LstmState {
        let gates = gates_x + self.lstm_hh.forward(state.h);
        let mut g = gates.chunk(4, 1).into_iter();
        let (Some(i), Some(f), Some(gg), Some(o)) = (g.next(), g.next(), g.next(), g.next()) else {
            unreachable!("chunk(4) of a 4·m wide tensor gives four parts")
        };
        let c = sigmoid(f) * state.c + sigmoid(i) * tanh(gg);
        let h = sigmoid(o) * tanh(c.clone());
        LstmState { c, h }
    }

    /// Splits the head output [.., d, 3K]; `base` [.., d, 1] is added to the means when the
    /// head is residual (the input latent z_t, broadcast over the K components).
    fn split<const D: usize>(&self, raw: Tensor<D>, base: Tensor<D>) -> MixtureParams<D> {
        let k = self.mixtures;
        let last = D - 1;
        let mean = raw.clone().narrow(last, k, k);
        MixtureParams {
            logmix: log_softmax(raw.clone().narrow(last, 0, k), last),
            mean: if self.residual { mean + base } else { mean },
            logstd: raw.narrow(last, 2 * k, k),
        }
    }

    /// One step: `z` [B, d], `a` [B, 3], state (c, h) → mixture over z_{t+1} and (c', h').
    pub fn step(
        &self,
        z: Tensor<2>,
        a: Tensor<2>,
        state: LstmState,
    ) -> (MixtureParams<3>, LstmState) {
        let base: Tensor<3> = z.clone().unsqueeze_dim(2);
        let x = Tensor::cat(vec![z, a], 1);
        let next = self.cell(self.lstm_ih.forward(x), state);
        let b = next.h.dims()[0];
        let raw: Tensor<3> =
            self.head
                .forward(next.h.clone())
                .reshape([b, self.z_dim, 3 * self.mixtures]);
        (self.split(raw, base), next)
    }

    /// A whole sequence: `z` [B, T, d], `a` [B, T, 3] from `state` → mixtures [B, T, d, K] for
    /// z_{1..T} and the final state.
    pub fn forward_seq(
        &self,
        z: Tensor<3>,
        a: Tensor<3>,
        state: LstmState,
    ) -> (MixtureParams<4>, LstmState) {
        let [b, t, _] = z.dims();
        let base: Tensor<4> = z.clone().unsqueeze_dim(3);
        let gx = self.lstm_ih.forward(Tensor::cat(vec![z, a], 2));
        let mut st = state;
        let mut hs = Vec::with_capacity(t);
        for i in 0..t {
            let gxi: Tensor<2> = gx.clone().narrow(1, i, 1).squeeze_dim(1);
            st = self.cell(gxi, st);
            hs.push(st.h.clone());
        }
        let h: Tensor<3> = Tensor::stack(hs, 1);
        let raw: Tensor<4> = self
            .head
            .forward(h)
            .reshape([b, t, self.z_dim, 3 * self.mixtures]);
        (self.split(raw, base), st)
    }
}

/// Per-transition mixture NLL averaged over latent dims: `target` [B, T, d] → [B, T].
pub fn mixture_nll(p: &MixtureParams<4>, target: Tensor<3>) -> Tensor<2> {
    let y: Tensor<4> = target.unsqueeze_dim(3);
    let inv_std = (-p.logstd.clone()).exp();
    let zsc = (y - p.mean.clone()) * inv_std;
    let log_n = zsc.square() * (-0.5) - p.logstd.clone() - HALF_LN_2PI;
    let lp = p.logmix.clone() + log_n;
    let m = lp.clone().max_dim(3).detach();
    let lse: Tensor<4> = (lp - m.clone()).exp().sum_dim(3).log() + m;
    let nll: Tensor<3> = -lse.squeeze_dim(3);
    nll.mean_dim(2).squeeze_dim(2)
}

/// Masked mean NLL: `mask` [B, T] is 1 for real transitions and 0 for padding (the original
/// had no mask and counted padded steps).
pub fn mdn_loss(p: &MixtureParams<4>, target: Tensor<3>, mask: Tensor<2>) -> Tensor<1> {
    let nll = mixture_nll(p, target);
    let count = mask.clone().sum().clamp_min(1.0);
    (nll * mask).sum() / count
}

/// Deterministic next latent: Σ_k softmax(logmix / τ)_k · μ_k (τ = 0.1 in planning and
/// ReQueST). Differentiable, so gradients reach the actions.
pub fn mixture_mean<const D: usize, const DM1: usize>(
    p: &MixtureParams<D>,
    temperature: f32,
) -> Tensor<DM1> {
    let last = D - 1;
    let w = softmax(p.logmix.clone() / temperature.max(1e-6), last);
    (w * p.mean.clone()).sum_dim(last).squeeze_dim(last)
}

/// [`mixture_mean`] on host copies of [`MixtureParams<3>`] (row-major `[B, d, K]`), for callers
/// that mix temperatures in one batch (the service); returns `[B, d]` row-major.
pub fn mixture_mean_host(logmix: &[f32], mean: &[f32], k: usize, temperature: f32) -> Vec<f32> {
    let tau = temperature.max(1e-6);
    let k = k.max(1);
    logmix
        .chunks_exact(k)
        .zip(mean.chunks_exact(k))
        .map(|(lm, mu)| {
            let mx = lm.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b / tau));
            let (mut num, mut den) = (0f32, 0f32);
            for (&l, &m) in lm.iter().zip(mu) {
                let w = (l / tau - mx).exp();
                num += w * m;
                den += w;
            }
            num / den
        })
        .collect()
}

/// Sampled next latent at temperature τ, per latent dimension independently: pick component k
/// from softmax(logmix / τ), then z = μ_k + σ_k · ε · √τ. Inputs are host copies of
/// [`MixtureParams<3>`] as row-major `[B, d, K]`; returns `[B, d]` row-major.
pub fn sample_mixture(
    logmix: &[f32],
    mean: &[f32],
    logstd: &[f32],
    k: usize,
    temperature: f32,
    rng: &mut impl Rng,
) -> Vec<f32> {
    let tau = temperature.max(1e-6);
    let n = logmix.len() / k.max(1);
    let mut out = Vec::with_capacity(n);
    let mut w = vec![0f32; k];
    for row in 0..n {
        let lm = &logmix[row * k..(row + 1) * k];
        let mx = lm.iter().fold(f32::NEG_INFINITY, |a, &b| a.max(b / tau));
        let mut total = 0.0;
        for (wi, &l) in w.iter_mut().zip(lm) {
            *wi = (l / tau - mx).exp();
            total += *wi;
        }
        let mut u: f32 = rng.random::<f32>() * total;
        let mut pick = k - 1;
        for (i, &wi) in w.iter().enumerate() {
            if u < wi {
                pick = i;
                break;
            }
            u -= wi;
        }
        let mu = mean[row * k + pick];
        let sd = logstd[row * k + pick].exp();
        out.push(mu + sd * standard_normal(rng) * tau.sqrt());
    }
    out
}

/// One N(0, 1) draw (`rand_distr`'s ziggurat; deterministic for a seeded `rng`).
pub fn standard_normal(rng: &mut impl Rng) -> f32 {
    rng.sample(rand_distr::StandardNormal)
}
