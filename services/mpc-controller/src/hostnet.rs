//! The world model's inference path at control rate, written out on `dropj-kernels`' matrix
//! products instead of burn's op graph: the VAE encoder's posterior mean μ (convolutions as
//! im2col + one product each, ReLU, then `fc_mu`) and the MDN-RNN's deterministic step
//! (`(h', c') = LSTM([z, a], (h, c))`, then z' = Σ_k softmax(logit_k / τ) · mean_k per latent
//! dimension, means offset by z when the head is residual).
//!
//! burn's CPU backend pays a fixed cost per op, and a 15-candidate, 15-step rollout is a few
//! hundred small ops; here a step is three products and two loops over preallocated buffers.
//! The weights are copied once from a loaded burn `WorldModel` through the world model's
//! `mirror` (the parameter table the kernels share with burn, checked name by name), so both
//! paths compute the same network; `tests/hostnet.rs` compares them.

use dropj_kernels::conv::{Geom, im2col};
use dropj_kernels::linalg::{Op, matmul};
// The branch-free exp / σ / tanh of the kernels' MDN-RNN training (tested there against f64).
use dropj_kernels::mdn::MdnNet;
use dropj_kernels::mdn::{exp_fast, sigmoid_fast as sigmoid, tanh_fast as tanh};
use dropj_kernels::vae::VaeNet;
use dropj_kernels::{Slot, vae::VaeSpec};
use dropj_world_model::WorldModel;
use dropj_world_model::mirror::{mdn_spec, read_params, vae_spec};

use crate::MpcError;

/// Action width (steer, gas, brake).
pub const ACTION_DIM: usize = 3;

#[derive(Debug, Clone)]
struct ConvL {
    geom: Geom,
    c_out: usize,
    /// `[c_out, c_in·k·k]`.
    w: Vec<f32>,
    b: Vec<f32>,
}

/// Work buffers of one batched step (resized on demand, reused across calls).
#[derive(Debug, Default, Clone)]
pub struct StepScratch {
    x: Vec<f32>,
    gates: Vec<f32>,
    head: Vec<f32>,
    /// (c, h) of [`HostWorldModel::step_row`]'s next step, swapped into place.
    c_row: Vec<f32>,
    h_row: Vec<f32>,
}

/// The VAE encoder and MDN-RNN weights on the host, in the kernels' (burn's) layouts.
#[derive(Debug, Clone)]
pub struct HostWorldModel {
    d: usize,
    m: usize,
    k: usize,
    residual: bool,
    size_px: usize,
    /// `[W_ih; W_hh]`: `[d + A + m, 4m]`.
    w_x: Vec<f32>,
    /// b_ih + b_hh, `[4m]`.
    b_gates: Vec<f32>,
    /// `[m, d·3K]`.
    w_head: Vec<f32>,
    b_head: Vec<f32>,
    enc: Vec<ConvL>,
    flat: usize,
    /// `[flat, d]`.
    w_mu: Vec<f32>,
    b_mu: Vec<f32>,
}

fn take<'a>(slots: &[Slot], flat: &'a [f32], name: &str) -> Result<&'a [f32], MpcError> {
    slots
        .iter()
        .find(|s| s.name == name)
        .map(|s| &flat[s.range()])
        .ok_or_else(|| MpcError::Model(format!("the world model has no tensor {name}")))
}

fn model_err(e: impl std::fmt::Display) -> MpcError {
    MpcError::Model(e.to_string())
}

impl HostWorldModel {
    /// Copies the weights of a loaded burn world model.
    pub fn from_burn(wm: &WorldModel) -> Result<HostWorldModel, MpcError> {
        let mspec = mdn_spec(&wm.mdn).map_err(model_err)?;
        if mspec.action_dim != ACTION_DIM {
            return Err(MpcError::Model(format!(
                "the MDN-RNN takes {} action values, the car has {ACTION_DIM}",
                mspec.action_dim
            )));
        }
        let mnet = MdnNet::new(mspec).map_err(model_err)?;
        let mp = read_params(&wm.mdn, mnet.slots()).map_err(model_err)?;
        let ms = mnet.slots();
        let b_ih = take(ms, &mp, "lstm_ih.bias")?;
        let b_hh = take(ms, &mp, "lstm_hh.bias")?;
        let vspec: VaeSpec = vae_spec(&wm.vae).map_err(model_err)?;
        let vnet = VaeNet::new(vspec.clone()).map_err(model_err)?;
        let vp = read_params(&wm.vae, vnet.slots()).map_err(model_err)?;
        let vs = vnet.slots();
        let (mut c, mut side) = (3, vspec.input_size_px);
        let mut enc = Vec::new();
        for (i, l) in vspec.encoder.iter().enumerate() {
            let geom = Geom::new(c, side, side, l.kernel, l.stride, l.padding)
                .ok_or_else(|| MpcError::Model(format!("encoder layer {i} has no output")))?;
            enc.push(ConvL {
                geom,
                c_out: l.out_channels,
                w: take(vs, &vp, &format!("encoder.{i}.weight"))?.to_vec(),
                b: take(vs, &vp, &format!("encoder.{i}.bias"))?.to_vec(),
            });
            c = l.out_channels;
            side = geom.ho;
        }
        Ok(HostWorldModel {
            d: mspec.z_dim,
            m: mspec.hidden,
            k: mspec.mixtures,
            residual: mspec.residual,
            size_px: vspec.input_size_px,
            w_x: [
                take(ms, &mp, "lstm_ih.weight")?,
                take(ms, &mp, "lstm_hh.weight")?,
            ]
            .concat(),
            b_gates: b_ih.iter().zip(b_hh).map(|(a, b)| a + b).collect(),
            w_head: take(ms, &mp, "head.weight")?.to_vec(),
            b_head: take(ms, &mp, "head.bias")?.to_vec(),
            enc,
            flat: c * side * side,
            w_mu: take(vs, &vp, "fc_mu.weight")?.to_vec(),
            b_mu: take(vs, &vp, "fc_mu.bias")?.to_vec(),
        })
    }

    /// Latent dimension d.
    pub fn z_dim(&self) -> usize {
        self.d
    }

    /// LSTM units m.
    pub fn hidden(&self) -> usize {
        self.m
    }

    /// `d + 2m`: the width of a state `[z | c | h]`.
    pub fn state_dim(&self) -> usize {
        self.d + 2 * self.m
    }

    /// Frame side in pixels.
    pub fn size_px(&self) -> usize {
        self.size_px
    }

    /// Multiply-adds of one [`encode_mu`](Self::encode_mu): each convolution's
    /// `c_out · (c_in·k²) · positions`, then `fc_mu`'s `flat · d` (what a roofline counts).
    pub fn encode_macs(&self) -> u64 {
        let conv: usize = self
            .enc
            .iter()
            .map(|l| l.c_out * l.geom.rows() * l.geom.out_positions())
            .sum();
        (conv + self.flat * self.d) as u64
    }

    /// Multiply-adds of one row of [`step_mean`](Self::step_mean): the gate product
    /// `(d + 3 + m) · 4m` and the mixture head `m · 3Kd`.
    pub fn step_macs(&self) -> u64 {
        let (d, m, k) = (self.d, self.m, self.k);
        ((d + ACTION_DIM + m) * 4 * m + m * 3 * k * d) as u64
    }

    /// μ of one rgb8 HWC frame of `size_px`² pixels (values /255, as the world model reads
    /// frames).
    pub fn encode_mu(&self, frame: &[u8]) -> Result<Vec<f32>, MpcError> {
        let s = self.size_px;
        if frame.len() != s * s * 3 {
            return Err(MpcError::Frame(format!(
                "{} bytes, expected {s}×{s}×3 = {}",
                frame.len(),
                s * s * 3
            )));
        }
        let plane = s * s;
        let mut x = vec![0f32; 3 * plane];
        for (p, px) in frame.chunks_exact(3).enumerate() {
            x[p] = f32::from(px[0]) / 255.0;
            x[plane + p] = f32::from(px[1]) / 255.0;
            x[2 * plane + p] = f32::from(px[2]) / 255.0;
        }
        let mut cols = Vec::new();
        for l in &self.enc {
            let g = &l.geom;
            let p = g.out_positions();
            cols.resize(g.rows() * p, 0.0);
            im2col(g, 1, &x, &mut cols);
            let mut y = vec![0f32; l.c_out * p];
            for (row, &b) in y.chunks_exact_mut(p).zip(&l.b) {
                row.fill(b);
            }
            matmul(
                l.c_out,
                p,
                g.rows(),
                &l.w,
                Op::N,
                &cols,
                Op::N,
                &mut y,
                true,
            );
            for v in &mut y {
                *v = v.max(0.0);
            }
            x = y;
        }
        debug_assert_eq!(x.len(), self.flat);
        let mut mu = self.b_mu.clone();
        matmul(
            1,
            self.d,
            self.flat,
            &x,
            Op::N,
            &self.w_mu,
            Op::N,
            &mut mu,
            true,
        );
        Ok(mu)
    }

    /// One row's deterministic step with (c, h) advanced in place: the next z into `z_next`
    /// (the controller's step on the real μ, and the diagnostics' rollouts of one candidate).
    #[allow(clippy::too_many_arguments)]
    pub fn step_row(
        &self,
        z: &[f32],
        a: [f32; ACTION_DIM],
        c: &mut Vec<f32>,
        h: &mut Vec<f32>,
        tau: f32,
        z_next: &mut [f32],
        scratch: &mut StepScratch,
    ) {
        let mut c1 = std::mem::take(&mut scratch.c_row);
        let mut h1 = std::mem::take(&mut scratch.h_row);
        c1.resize(self.m, 0.0);
        h1.resize(self.m, 0.0);
        self.step_mean(1, z, &a, c, h, tau, z_next, &mut c1, &mut h1, scratch);
        std::mem::swap(c, &mut c1);
        std::mem::swap(h, &mut h1);
        scratch.c_row = c1;
        scratch.h_row = h1;
    }

    /// One deterministic step for `b` rows: `z` `[b, d]`, raw actions `a` `[b, 3]`, `c`, `h`
    /// `[b, m]` → next z, c, h written into `z_out`, `c_out`, `h_out` (same shapes).
    #[allow(clippy::too_many_arguments)]
    pub fn step_mean(
        &self,
        b: usize,
        z: &[f32],
        a: &[f32],
        c: &[f32],
        h: &[f32],
        tau: f32,
        z_out: &mut [f32],
        c_out: &mut [f32],
        h_out: &mut [f32],
        scratch: &mut StepScratch,
    ) {
        let (d, m, k) = (self.d, self.m, self.k);
        let g4 = 4 * m;
        // Row-major [b, 4m] outputs: gemm computes them column-major as [4m, b], so the
        // weights' 4m outputs are its microkernel's rows even for a batch of ~10.
        // One product for both gate inputs: [z | a | h] · [W_ih; W_hh].
        let kx = d + ACTION_DIM + m;
        scratch.x.clear();
        for r in 0..b {
            scratch.x.extend_from_slice(&z[r * d..(r + 1) * d]);
            scratch
                .x
                .extend_from_slice(&a[r * ACTION_DIM..(r + 1) * ACTION_DIM]);
            scratch.x.extend_from_slice(&h[r * m..(r + 1) * m]);
        }
        scratch.gates.resize(b * g4, 0.0);
        let gates = &mut scratch.gates[..b * g4];
        for row in gates.chunks_exact_mut(g4) {
            row.copy_from_slice(&self.b_gates);
        }
        matmul(b, g4, kx, &scratch.x, Op::N, &self.w_x, Op::N, gates, true);
        // Gate activations in place, in contiguous runs (so the loops vectorise), then the cell.
        for r in 0..b {
            let g = &mut gates[r * g4..(r + 1) * g4];
            let (ifg, o) = g.split_at_mut(3 * m);
            let (if_, gg) = ifg.split_at_mut(2 * m);
            if_.iter_mut().for_each(|v| *v = sigmoid(*v));
            o.iter_mut().for_each(|v| *v = sigmoid(*v));
            gg.iter_mut().for_each(|v| *v = tanh(*v));
            let (i, f) = if_.split_at(m);
            let c1 = &mut c_out[r * m..(r + 1) * m];
            for (((cn, &c0), (&iv, &fv)), &gv) in c1
                .iter_mut()
                .zip(&c[r * m..(r + 1) * m])
                .zip(i.iter().zip(f.iter()))
                .zip(gg.iter())
            {
                *cn = fv * c0 + iv * gv;
            }
            for ((hn, &cn), &ov) in h_out[r * m..(r + 1) * m]
                .iter_mut()
                .zip(c1.iter())
                .zip(o.iter())
            {
                *hn = ov * tanh(cn);
            }
        }
        let hw = d * 3 * k;
        scratch.head.resize(b * hw, 0.0);
        let head = &mut scratch.head[..b * hw];
        for row in head.chunks_exact_mut(hw) {
            row.copy_from_slice(&self.b_head);
        }
        matmul(b, hw, m, h_out, Op::N, &self.w_head, Op::N, head, true);
        let inv_tau = 1.0 / tau.max(1e-6);
        for r in 0..b {
            for j in 0..d {
                let p = &head[r * hw + j * 3 * k..r * hw + (j + 1) * 3 * k];
                let (logit, mean) = (&p[..k], &p[k..2 * k]);
                let mx = logit.iter().fold(f32::NEG_INFINITY, |acc, &v| acc.max(v));
                let (mut num, mut den) = (0f32, 0f32);
                for (&l, &mu) in logit.iter().zip(mean) {
                    let w = exp_fast((l - mx) * inv_tau);
                    num += w * mu;
                    den += w;
                }
                let base = if self.residual { z[r * d + j] } else { 0.0 };
                z_out[r * d + j] = base + num / den;
            }
        }
    }
}
