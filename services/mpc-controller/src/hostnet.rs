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
use dropj_kernels::mdn::MdnNet;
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

/// eˣ to about 2 ulp for x in [−60, 88] (clamped outside), branch-free so loops over it
/// vectorise: Cephes' expf (2ⁿ · e^r, |r| ≤ ½ ln 2, degree-7 polynomial), the one
/// `dropj-kernels`' MDN-RNN training uses.
#[inline(always)]
fn exp_fast(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2²³: adding it rounds to an integer
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.clamp(-60.0, 88.0);
    let t = x * LOG2E + MAGIC;
    let nf = t - MAGIC;
    let ni = (t.to_bits() as i32).wrapping_sub(0x4B40_0000);
    let r = x - nf * LN2_HI - nf * LN2_LO;
    let mut p = 1.987_569_1e-4_f32;
    p = p * r + 1.398_199_9e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 0.166_666_65;
    p = p * r + 0.5;
    let er = p * r * r + r + 1.0;
    er * f32::from_bits((ni.wrapping_add(127) as u32) << 23)
}

/// σ(x) = 1 / (1 + e⁻ˣ) (absolute error ≲ 2e-7).
#[inline(always)]
fn sigmoid(x: f32) -> f32 {
    1.0 / (1.0 + exp_fast(-x))
}

/// tanh x = sign(x) · (1 − e^{−2|x|}) / (1 + e^{−2|x|}) (absolute error ≲ 3e-7).
#[inline(always)]
fn tanh(x: f32) -> f32 {
    let e = exp_fast(-2.0 * x.abs());
    ((1.0 - e) / (1.0 + e)).copysign(x)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn fast_exp_sigmoid_and_tanh_match_f64() {
        let mut worst = [0f64; 3];
        for i in 0..=200_000 {
            let x = -100.0 + i as f32 * 1e-3;
            let x64 = f64::from(x);
            if (-60.0..=88.0).contains(&x) {
                let e = x64.exp();
                worst[0] = worst[0].max((f64::from(exp_fast(x)) - e).abs() / e);
            }
            let s = 1.0 / (1.0 + (-x64).exp());
            worst[1] = worst[1].max((f64::from(sigmoid(x)) - s).abs());
            worst[2] = worst[2].max((f64::from(tanh(x)) - x64.tanh()).abs());
        }
        assert!(worst[0] < 3e-7, "exp rel {}", worst[0]);
        assert!(worst[1] < 2e-7, "sigmoid abs {}", worst[1]);
        assert!(worst[2] < 3e-7, "tanh abs {}", worst[2]);
        assert_eq!((tanh(-50.0), tanh(50.0), sigmoid(200.0)), (-1.0, 1.0, 1.0));
    }
}
