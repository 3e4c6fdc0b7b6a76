//! The world model's inference path at control rate, written out on `dropj-kernels`' matrix
//! products instead of burn's op graph: the VAE encoder's posterior mean μ (convolutions as
//! im2row + one product each on the channel-last image, ReLU, then `fc_mu`) and the MDN-RNN's
//! deterministic step (`(h', c') = LSTM([z, a], (h, c))`, then z' = Σ_k softmax(logit_k / τ) ·
//! mean_k per latent dimension, means offset by z when the head is residual).
//!
//! burn's CPU backend pays a fixed cost per op, and a 15-candidate, 15-step rollout is a few
//! hundred small ops; here a step is two products and two loops over preallocated buffers.
//! The weights are copied once from a loaded burn `WorldModel` through the world model's
//! `mirror` (the parameter table the kernels share with burn, checked name by name), so both
//! paths compute the same network; `services/mpc-controller/tests/planner.rs` compares them.
//!
//! Products of few rows (a rollout's 5–15 rows, the encoder's last layers with 4–64 output
//! positions) run on weights packed once at load ([`dropj_kernels::packed`]): `gemm` would
//! repack them on every call, which cost as much as the product or more (the encoder's last
//! layer, 4 positions × 3072 × 384: 0.39–0.49 ms on `gemm` in either orientation, 0.10–0.38 ms
//! packed, in the kernels bench's runs of 2026-12-24). The head's log σ columns, which the
//! mixture mean never reads, are left out of the packed head.

use dropj_kernels::conv::{Geom, im2row_hwc, im2row_hwc_range};
use dropj_kernels::linalg::{Op, matmul};
use dropj_kernels::packed::{Packed, matmul_packed, matmul_packed_par};
// The branch-free exp / σ / tanh of the kernels' MDN-RNN training (tested there against f64).
use dropj_kernels::mdn::MdnNet;
use dropj_kernels::mdn::{exp_fast, sigmoid_fast as sigmoid, tanh_fast as tanh};
use dropj_kernels::vae::VaeNet;
use dropj_kernels::{Slot, vae::VaeSpec};
use rayon::prelude::*;

use crate::WorldModel;
use crate::mirror::{mdn_spec, read_params, vae_spec};

/// Why the host-side path refused a model or a frame; one line meant for people.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum HostNetError {
    /// The world model could not be read into the host kernels.
    #[error("world model: {0}")]
    Model(String),
    /// An observation frame of the wrong size.
    #[error("observation frame: {0}")]
    Frame(String),
}

/// Action width (steer, gas, brake).
pub const ACTION_DIM: usize = 3;

/// Output positions from which an encoder layer runs on `gemm` (which packs the many patch
/// rows well) rather than on packed weights.
const GEMM_POSITIONS: usize = 100;
/// Multiply-adds from which an encoder layer splits over the rayon pool: its output positions
/// (`gemm` layers) or its output channels (packed layers).
const SPLIT_MACS: usize = 1_500_000;

/// An encoder layer's weight, `[c_out, k, k, c_in]` (burn's `[c_out, c_in, k, k]` permuted to
/// the channel-last patch order of `im2row_hwc`).
#[derive(Debug, Clone)]
enum ConvW {
    /// Row-major, the right operand of `gemm` used transposed (many output positions).
    Gemm(Vec<f32>),
    /// Packed for few output positions.
    Packed(Packed),
}

#[derive(Debug, Clone)]
struct ConvL {
    geom: Geom,
    c_out: usize,
    w: ConvW,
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
    /// `[W_ih; W_hh]`: `[d + A + m, 4m]`, packed.
    w_x: Packed,
    /// b_ih + b_hh, `[4m]`.
    b_gates: Vec<f32>,
    /// The head's logit and mean columns, `[m, d·2K]` (per latent j: K logits, K means),
    /// packed.
    w_head: Packed,
    b_head: Vec<f32>,
    enc: Vec<ConvL>,
    flat: usize,
    /// `fc_mu`'s `[flat, d]` with its rows in the channel-last order of the last layer's
    /// output, packed.
    w_mu: Packed,
    b_mu: Vec<f32>,
}

fn take<'a>(slots: &[Slot], flat: &'a [f32], name: &str) -> Result<&'a [f32], HostNetError> {
    slots
        .iter()
        .find(|s| s.name == name)
        .map(|s| &flat[s.range()])
        .ok_or_else(|| HostNetError::Model(format!("the world model has no tensor {name}")))
}

fn model_err(e: impl std::fmt::Display) -> HostNetError {
    HostNetError::Model(e.to_string())
}

impl HostWorldModel {
    /// Copies the weights of a loaded burn world model.
    pub fn from_burn(wm: &WorldModel) -> Result<HostWorldModel, HostNetError> {
        let mspec = mdn_spec(&wm.mdn).map_err(model_err)?;
        if mspec.action_dim != ACTION_DIM {
            return Err(HostNetError::Model(format!(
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
                .ok_or_else(|| HostNetError::Model(format!("encoder layer {i} has no output")))?;
            let w = take(vs, &vp, &format!("encoder.{i}.weight"))?;
            let (k, rows) = (geom.k, geom.rows());
            // [c_out, c, ki, kj] → [c_out, ki, kj, c]
            let hwc: Vec<f32> = (0..l.out_channels * rows)
                .map(|idx| {
                    let (o, r) = (idx / rows, idx % rows);
                    let (ki, kj, ch) = (r / (k * c), r / c % k, r % c);
                    w[o * rows + (ch * k + ki) * k + kj]
                })
                .collect();
            enc.push(ConvL {
                geom,
                c_out: l.out_channels,
                w: if geom.out_positions() >= GEMM_POSITIONS {
                    ConvW::Gemm(hwc)
                } else {
                    ConvW::Packed(Packed::from_nk(&hwc, l.out_channels, rows))
                },
                b: take(vs, &vp, &format!("encoder.{i}.bias"))?.to_vec(),
            });
            c = l.out_channels;
            side = geom.ho;
        }
        let (d, m, k) = (mspec.z_dim, mspec.hidden, mspec.mixtures);
        let flat = c * side * side;
        let w_mu = take(vs, &vp, "fc_mu.weight")?;
        if w_mu.len() != flat * d {
            return Err(HostNetError::Model(format!(
                "fc_mu has {} weights for {flat} inputs × {d}",
                w_mu.len()
            )));
        }
        let positions = side * side;
        // Row p·c + ch of the channel-last input is row ch·positions + p of burn's flatten.
        let w_mu_hwc: Vec<f32> = (0..flat * d)
            .map(|idx| {
                let (r, j) = (idx / d, idx % d);
                let (p, ch) = (r / c, r % c);
                w_mu[(ch * positions + p) * d + j]
            })
            .collect();
        let w_x = [
            take(ms, &mp, "lstm_ih.weight")?,
            take(ms, &mp, "lstm_hh.weight")?,
        ]
        .concat();
        let (w_head, b_head) = (take(ms, &mp, "head.weight")?, take(ms, &mp, "head.bias")?);
        let (hw, hw2) = (d * 3 * k, d * 2 * k);
        // The columns the mixture mean reads: per latent j, its K logits and K means.
        let keep = |col: usize| (col / (2 * k)) * 3 * k + col % (2 * k);
        let head2: Vec<f32> = (0..m * hw2)
            .map(|idx| w_head[(idx / hw2) * hw + keep(idx % hw2)])
            .collect();
        Ok(HostWorldModel {
            d,
            m,
            k,
            residual: mspec.residual,
            size_px: vspec.input_size_px,
            w_x: Packed::from_kn(&w_x, d + ACTION_DIM + m, 4 * m),
            b_gates: b_ih.iter().zip(b_hh).map(|(a, b)| a + b).collect(),
            w_head: Packed::from_kn(&head2, m, hw2),
            b_head: (0..hw2).map(|col| b_head[keep(col)]).collect(),
            enc,
            flat,
            w_mu: Packed::from_kn(&w_mu_hwc, flat, d),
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
    /// `(d + 3 + m) · 4m` and the mixture head's logits and means `m · 2Kd` (its log σ are
    /// never computed).
    pub fn step_macs(&self) -> u64 {
        let (d, m, k) = (self.d, self.m, self.k);
        ((d + ACTION_DIM + m) * 4 * m + m * 2 * k * d) as u64
    }

    /// μ of one rgb8 HWC frame of `size_px`² pixels (values /255, as the world model reads
    /// frames).
    ///
    /// Runs on a worker of the current rayon pool (in place when called from one), as
    /// `Planner::plan` does.
    pub fn encode_mu(&self, frame: &[u8]) -> Result<Vec<f32>, HostNetError> {
        rayon::scope(|_| self.encode_here(frame))
    }

    fn encode_here(&self, frame: &[u8]) -> Result<Vec<f32>, HostNetError> {
        let s = self.size_px;
        if frame.len() != s * s * 3 {
            return Err(HostNetError::Frame(format!(
                "{} bytes, expected {s}×{s}×3 = {}",
                frame.len(),
                s * s * 3
            )));
        }
        // Channel-last throughout: the frame is HWC already.
        let mut x: Vec<f32> = frame.iter().map(|&v| f32::from(v) / 255.0).collect();
        let mut rows = Vec::new();
        let threads = rayon::current_num_threads();
        for l in &self.enc {
            let g = &l.geom;
            let p = g.out_positions();
            let split = threads > 1 && p * l.c_out * g.rows() >= SPLIT_MACS;
            let mut y = vec![0f32; p * l.c_out];
            for row in y.chunks_exact_mut(l.c_out) {
                row.copy_from_slice(&l.b);
            }
            match &l.w {
                ConvW::Gemm(w) if split => {
                    // Each core takes a contiguous run of positions: its patches and its
                    // rows of the output.
                    let per = p.div_ceil(threads);
                    let x = &x;
                    y.par_chunks_mut(per * l.c_out)
                        .enumerate()
                        .for_each(|(i, ys)| {
                            let n = ys.len() / l.c_out;
                            let mut rows = vec![0f32; n * g.rows()];
                            im2row_hwc_range(g, x, i * per..i * per + n, &mut rows);
                            matmul(n, l.c_out, g.rows(), &rows, Op::N, w, Op::T, ys, true);
                        });
                }
                ConvW::Gemm(w) => {
                    rows.resize(g.rows() * p, 0.0);
                    im2row_hwc(g, &x, &mut rows);
                    matmul(p, l.c_out, g.rows(), &rows, Op::N, w, Op::T, &mut y, true);
                }
                ConvW::Packed(w) => {
                    rows.resize(g.rows() * p, 0.0);
                    im2row_hwc(g, &x, &mut rows);
                    if split {
                        matmul_packed_par(p, &rows, w, &mut y, threads);
                    } else {
                        matmul_packed(p, &rows, w, &mut y);
                    }
                }
            }
            for v in &mut y {
                *v = v.max(0.0);
            }
            x = y;
        }
        debug_assert_eq!(x.len(), self.flat);
        let mut mu = self.b_mu.clone();
        matmul_packed(1, &x, &self.w_mu, &mut mu);
        Ok(mu)
    }

    /// One row's deterministic step with (c, h) advanced in place: the next z into `z_next`
    /// (the diagnostics' rollouts of one candidate).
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
        self.in_place(c, h, scratch, |c, h, c1, h1, s| {
            self.step_mean(1, z, &a, c, h, tau, z_next, c1, h1, s);
        });
    }

    /// One row's LSTM step with (c, h) advanced in place, without the mixture head: the
    /// controller's step on the real μ, which keeps (c, h) only.
    pub fn advance_row(
        &self,
        z: &[f32],
        a: [f32; ACTION_DIM],
        c: &mut Vec<f32>,
        h: &mut Vec<f32>,
        scratch: &mut StepScratch,
    ) {
        self.in_place(c, h, scratch, |c, h, c1, h1, s| {
            self.lstm(1, z, &a, c, h, c1, h1, s);
        });
    }

    /// Runs a one-row `step` from (c, h) into the scratch's (c', h'), then swaps them into
    /// place.
    fn in_place(
        &self,
        c: &mut Vec<f32>,
        h: &mut Vec<f32>,
        scratch: &mut StepScratch,
        step: impl FnOnce(&[f32], &[f32], &mut [f32], &mut [f32], &mut StepScratch),
    ) {
        let mut c1 = std::mem::take(&mut scratch.c_row);
        let mut h1 = std::mem::take(&mut scratch.h_row);
        c1.resize(self.m, 0.0);
        h1.resize(self.m, 0.0);
        step(c, h, &mut c1, &mut h1, scratch);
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
        self.lstm(b, z, a, c, h, c_out, h_out, scratch);
        self.mixture_mean(b, z, h_out, tau, z_out, scratch);
    }

    /// `(c', h') = LSTM([z, a], (h, c))` for `b` rows.
    #[allow(clippy::too_many_arguments)]
    fn lstm(
        &self,
        b: usize,
        z: &[f32],
        a: &[f32],
        c: &[f32],
        h: &[f32],
        c_out: &mut [f32],
        h_out: &mut [f32],
        scratch: &mut StepScratch,
    ) {
        let (d, m) = (self.d, self.m);
        let g4 = 4 * m;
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
        debug_assert_eq!(self.w_x.k(), kx);
        matmul_packed(b, &scratch.x, &self.w_x, gates);
        // Gate activations in place, in contiguous runs (so the loops vectorise), then the cell.
        cells(b, m, gates, c, c_out, h_out);
    }

    /// z' = Σ_k softmax(logit_k / τ) · mean_k per latent (offset by z when residual), from
    /// the new h of `b` rows.
    fn mixture_mean(
        &self,
        b: usize,
        z: &[f32],
        h_out: &[f32],
        tau: f32,
        z_out: &mut [f32],
        scratch: &mut StepScratch,
    ) {
        let (d, m, k) = (self.d, self.m, self.k);
        let hw = d * 2 * k;
        scratch.head.resize(b * hw, 0.0);
        let head = &mut scratch.head[..b * hw];
        for row in head.chunks_exact_mut(hw) {
            row.copy_from_slice(&self.b_head);
        }
        matmul_packed(b, &h_out[..b * m], &self.w_head, head);
        let inv_tau = 1.0 / tau.max(1e-6);
        for r in 0..b {
            for j in 0..d {
                let p = &head[r * hw + j * 2 * k..r * hw + (j + 1) * 2 * k];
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

/// For each of `b` rows: the gate activations of `gates` (`[i, f, g, o]`, m each) in place,
/// then c' = f·c + i·g and h' = o·tanh(c'). Compiled for AVX2 + FMA where the CPU has them
/// (the same arithmetic, 8 lanes at a time).
#[multiversion::multiversion(targets("x86_64+avx2+fma", "aarch64+neon"))]
fn cells(b: usize, m: usize, gates: &mut [f32], c: &[f32], c_out: &mut [f32], h_out: &mut [f32]) {
    let g4 = 4 * m;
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
}
