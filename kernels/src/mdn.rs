//! The MDN-RNN's training loss and its gradient, derived by hand: an LSTM over `[z_t, a_t]`
//! from the zero state, a factorised Gaussian-mixture head over the next latent, and the masked
//! mean mixture NLL — the same function as the world model's burn `MdnRnn::forward_seq` +
//! `mdn_loss`, with its parameters in one flat vector in burn's layouts.
//!
//! **Layout.** Parameters, in this order: `lstm_ih.weight` [d + A, 4m], `lstm_ih.bias` \[4m\],
//! `lstm_hh.weight` [m, 4m], `lstm_hh.bias` \[4m\], `head.weight` [m, d·3K], `head.bias` [d·3K]
//! (burn `Linear`: y = x·W + b, W stored [d_in, d_out] row-major). Gates are PyTorch's chunks
//! i, f, g, o; head row j·3K + (0..K | K..2K | 2K..3K) holds logits | means | log σ of latent
//! dimension j; means get `z_t[j]` added when the spec is residual.
//!
//! **Speed.** The batch is split into one contiguous slice of sequences per rayon thread; each
//! thread runs single-threaded `gemm` products on its slice, time-major (row = t·Bs + b), and
//! fills its own gradient buffer, which are then summed (each already scaled by the global mask
//! count). Per slice: the input projection of all steps is one product, the recurrent product
//! one per step; forward keeps every step's gate activations, cells and tanh(cell); backward
//! writes the gate gradients over the stored activations in place, pushes dh back one step with
//! one product per step, and forms dW_ih, dW_hh and the head gradients as one product each
//! over all Bs·T rows. Internally the head's output columns are regrouped as [logits | means |
//! log σ] × K × d (a copy of the head weights per call, undone on its gradient), so the loss runs
//! over contiguous length-d lanes; the exponentials are a branch-free polynomial, so those loops
//! and the gate loops vectorise. W_hhᵀ is copied once per call so dh·W_hhᵀ is a plain product.
//! Work buffers are pooled in the [`MdnNet`] and reused, not allocated and zeroed per call.

use std::ops::Range;
use std::sync::Mutex;

use rayon::prelude::*;

use crate::KernelError;
use crate::linalg::{Op, matmul};
use crate::split_ranges;

/// ½ ln 2π.
const HALF_LN_2PI: f32 = 0.918_938_5;

/// The names of the six parameter tensors, in their order in the flat vector.
pub const PARAM_NAMES: [&str; 6] = [
    "lstm_ih.weight",
    "lstm_ih.bias",
    "lstm_hh.weight",
    "lstm_hh.bias",
    "head.weight",
    "head.bias",
];

/// Sizes of an MDN-RNN (the world model's `MdnConfig`).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct MdnSpec {
    /// Latent dimension d.
    pub z_dim: usize,
    /// Action dimension A (3 for the car).
    pub action_dim: usize,
    /// LSTM units m.
    pub hidden: usize,
    /// Mixture components K per latent dimension.
    pub mixtures: usize,
    /// Means are `z_t[j] + head output` instead of the head output alone.
    pub residual: bool,
}

pub use crate::Slot;

/// One training batch, all row-major f32.
#[derive(Debug, Clone, Copy)]
pub struct MdnBatch<'a> {
    /// Sequences B.
    pub b: usize,
    /// Steps per sequence T.
    pub t: usize,
    /// Input latents z_t, [B, T, d].
    pub z: &'a [f32],
    /// Actions a_t, [B, T, A].
    pub a: &'a [f32],
    /// Next latents (the targets of step t), [B, T, d].
    pub target: &'a [f32],
    /// 1 for a real transition, 0 for padding, [B, T].
    pub mask: &'a [f32],
}

/// An MDN-RNN of a given [`MdnSpec`]: knows the parameter layout and computes the loss and its
/// gradient for any parameter vector. It keeps the work buffers of finished calls for the next
/// ones (one set per thread that ran a slice: ≈ 5 MB each for 16 sequences × 32 steps at
/// m = 256); a clone starts with none.
pub struct MdnNet {
    spec: MdnSpec,
    tensors: Vec<Slot>,
    count: usize,
    /// Workspaces of finished slice passes, reused by the next ones.
    work: Mutex<Vec<Work>>,
    /// Per-slice gradient buffers and the W_hhᵀ copy, kept between calls (fresh megabyte
    /// allocations cost a page fault per 4 KiB on every step).
    grads: Mutex<Vec<Vec<f32>>>,
}

impl Clone for MdnNet {
    fn clone(&self) -> MdnNet {
        MdnNet {
            spec: self.spec,
            tensors: self.tensors.clone(),
            count: self.count,
            work: Mutex::new(Vec::new()),
            grads: Mutex::new(Vec::new()),
        }
    }
}

impl std::fmt::Debug for MdnNet {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("MdnNet")
            .field("spec", &self.spec)
            .field("tensors", &self.tensors)
            .field("count", &self.count)
            .finish_non_exhaustive()
    }
}

/// The parameters as the kernels read them: views into the flat vector, except the head,
/// whose output columns are permuted from burn's `j·3K + s·K + k` to `(s·K + k)·d + j`
/// (`s` = 0 logits, 1 means, 2 log σ), so the loss runs over contiguous length-d lanes.
struct Params<'p> {
    w_ih: &'p [f32],
    b_ih: &'p [f32],
    w_hh: &'p [f32],
    b_hh: &'p [f32],
    /// Head weight [m, d·3K], columns permuted.
    w_head: Vec<f32>,
    /// Head bias [d·3K], permuted.
    b_head: Vec<f32>,
}

/// Rows of `src` in burn's head column order → `dst` in the internal one (see [`Params`]):
/// column j·3K + r goes to r·d + j.
fn permute_head(src: &[f32], dst: &mut [f32], d: usize, k: usize) {
    let hw = 3 * k * d;
    for (s_row, d_row) in src.chunks_exact(hw).zip(dst.chunks_exact_mut(hw)) {
        for (j, part) in s_row.chunks_exact(3 * k).enumerate() {
            for (r, &v) in part.iter().enumerate() {
                d_row[r * d + j] = v;
            }
        }
    }
}

/// The inverse of [`permute_head`].
fn unpermute_head(src: &[f32], dst: &mut [f32], d: usize, k: usize) {
    let hw = 3 * k * d;
    for (s_row, d_row) in src.chunks_exact(hw).zip(dst.chunks_exact_mut(hw)) {
        for (j, part) in d_row.chunks_exact_mut(3 * k).enumerate() {
            for (r, v) in part.iter_mut().enumerate() {
                *v = s_row[r * d + j];
            }
        }
    }
}

/// `dst` [cols, rows] = `src` [rows, cols]ᵀ, in 16 × 16 tiles so both sides stay in cache.
fn transpose(src: &[f32], rows: usize, cols: usize, dst: &mut [f32]) {
    const TILE: usize = 16;
    for r0 in (0..rows).step_by(TILE) {
        for c0 in (0..cols).step_by(TILE) {
            for r in r0..(r0 + TILE).min(rows) {
                for c in c0..(c0 + TILE).min(cols) {
                    dst[c * rows + r] = src[r * cols + c];
                }
            }
        }
    }
}

impl MdnNet {
    /// The network of `spec`; z_dim, hidden and mixtures must be at least 1.
    pub fn new(spec: MdnSpec) -> Result<MdnNet, KernelError> {
        if spec.z_dim == 0 || spec.hidden == 0 || spec.mixtures == 0 {
            return Err(KernelError::Shape(format!(
                "mdn: z_dim, hidden and mixtures must be ≥ 1, got {spec:?}"
            )));
        }
        let (d, m) = (spec.z_dim, spec.hidden);
        let too_big = || KernelError::Shape(format!("mdn: {spec:?} has too many parameters"));
        let input = d.checked_add(spec.action_dim).ok_or_else(too_big)?;
        let head = spec
            .mixtures
            .checked_mul(3)
            .and_then(|h| h.checked_mul(d))
            .ok_or_else(too_big)?;
        let m4 = m.checked_mul(4).ok_or_else(too_big)?;
        // Every size below is at most this total, so none overflows.
        let total = [(input, m4), (1, m4), (m, m4), (1, m4), (m, head), (1, head)]
            .into_iter()
            .try_fold(0usize, |acc, (r, c)| {
                r.checked_mul(c).and_then(|n| acc.checked_add(n))
            })
            .ok_or_else(too_big)?;
        let shapes = [
            vec![input, m4],
            vec![m4],
            vec![m, m4],
            vec![m4],
            vec![m, head],
            vec![head],
        ];
        let mut offset = 0;
        let mut tensors = Vec::with_capacity(6);
        for (name, shape) in PARAM_NAMES.into_iter().zip(shapes) {
            let t = Slot {
                name: name.to_string(),
                offset,
                shape,
            };
            offset += t.len();
            tensors.push(t);
        }
        debug_assert_eq!(offset, total);
        Ok(MdnNet {
            spec,
            tensors,
            count: total,
            work: Mutex::new(Vec::new()),
            grads: Mutex::new(Vec::new()),
        })
    }

    /// The sizes this network was built with.
    pub fn spec(&self) -> MdnSpec {
        self.spec
    }

    /// Length of the flat parameter (and gradient) vector.
    pub fn param_count(&self) -> usize {
        self.count
    }

    /// The six parameter tensors, in order (see [`PARAM_NAMES`]).
    pub fn slots(&self) -> &[Slot] {
        &self.tensors
    }

    /// The parameter tensor called `name` (e.g. `"lstm_hh.weight"`), if there is one.
    pub fn tensor(&self, name: &str) -> Option<&Slot> {
        self.tensors.iter().find(|t| t.name == name)
    }

    /// Forward + backward from the zero state; writes dLoss/dparams into `grad`
    /// (overwritten, length param_count) and returns the loss.
    pub fn loss_and_grad(
        &self,
        params: &[f32],
        batch: &MdnBatch<'_>,
        grad: &mut [f32],
    ) -> Result<f32, KernelError> {
        if grad.len() != self.count {
            return Err(KernelError::Shape(format!(
                "mdn: grad has {} values, want param_count {}",
                grad.len(),
                self.count
            )));
        }
        let inv_count = self.check(params, batch)?;
        let p = self.params(params);
        // W_hhᵀ [4m, m] stored as is, so dh_prev = dgates·W_hhᵀ is a plain (N, N) product
        // (gemm is 6× slower on the transposed view with Bs rows).
        let (m, g4) = (self.spec.hidden, 4 * self.spec.hidden);
        let mut w_hh_t = self.take_grad(g4 * m);
        transpose(p.w_hh, m, g4, &mut w_hh_t);
        let ranges = split_ranges(batch.b, rayon::current_num_threads());
        let parts: Vec<(f64, Vec<f32>)> = ranges
            .into_par_iter()
            .map(|rows| {
                let mut g = self.take_grad(self.count);
                let l = self.slice_pass(&p, batch, rows, inv_count, Some((&mut g, &w_hh_t)));
                (l, g)
            })
            .collect();
        // Sum the slices' gradients (in slice order, so the result does not depend on timing)
        // and put the head back into burn's layout.
        let mut loss = 0f64;
        let mut sum: Option<Vec<f32>> = None;
        for (l, g) in parts {
            loss += l;
            match sum.as_mut() {
                None => sum = Some(g),
                Some(acc) => {
                    for (a, &v) in acc.iter_mut().zip(&g) {
                        *a += v;
                    }
                    self.put_grad(g);
                }
            }
        }
        self.put_grad(w_hh_t);
        let sum = sum.unwrap_or_else(|| vec![0f32; self.count]);
        let head = self.tensors[4].offset;
        let (d, k) = (self.spec.z_dim, self.spec.mixtures);
        grad[..head].copy_from_slice(&sum[..head]);
        unpermute_head(&sum[head..], &mut grad[head..], d, k);
        self.put_grad(sum);
        Ok(loss as f32)
    }

    /// Forward only (the same loss), for tests and validation.
    pub fn loss(&self, params: &[f32], batch: &MdnBatch<'_>) -> Result<f32, KernelError> {
        let inv_count = self.check(params, batch)?;
        let p = self.params(params);
        let ranges = split_ranges(batch.b, rayon::current_num_threads());
        let parts: Vec<f64> = ranges
            .into_par_iter()
            .map(|rows| self.slice_pass(&p, batch, rows, inv_count, None))
            .collect();
        Ok(parts.iter().sum::<f64>() as f32)
    }

    /// Checks every length and returns 1 / max(Σ mask, 1).
    fn check(&self, params: &[f32], batch: &MdnBatch<'_>) -> Result<f32, KernelError> {
        if params.len() != self.count {
            return Err(KernelError::Shape(format!(
                "mdn: params has {} values, want param_count {}",
                params.len(),
                self.count
            )));
        }
        let (b, t) = (batch.b, batch.t);
        let (d, na) = (self.spec.z_dim, self.spec.action_dim);
        let want = |name: &str, got: usize, per: usize| -> Result<(), KernelError> {
            let n = b.checked_mul(t).and_then(|bt| bt.checked_mul(per));
            if n == Some(got) {
                Ok(())
            } else {
                Err(KernelError::Shape(format!(
                    "mdn: {name} has {got} values, want B·T·{per} = {b}·{t}·{per}"
                )))
            }
        };
        want("z", batch.z.len(), d)?;
        want("a", batch.a.len(), na)?;
        want("target", batch.target.len(), d)?;
        want("mask", batch.mask.len(), 1)?;
        let total: f64 = batch.mask.iter().map(|&v| f64::from(v)).sum();
        Ok((1.0 / total.max(1.0)) as f32)
    }

    /// Splits a flat parameter vector (length already checked) and permutes the head.
    fn params<'p>(&self, params: &'p [f32]) -> Params<'p> {
        let (d, k) = (self.spec.z_dim, self.spec.mixtures);
        let sl = |i: usize| &params[self.tensors[i].range()];
        let permute = |src: &[f32]| {
            let mut out = vec![0f32; src.len()];
            permute_head(src, &mut out, d, k);
            out
        };
        Params {
            w_ih: sl(0),
            b_ih: sl(1),
            w_hh: sl(2),
            b_hh: sl(3),
            w_head: permute(sl(4)),
            b_head: permute(sl(5)),
        }
    }

    /// Forward (and, with `back`, backward) over sequences `rows` of the batch; returns their
    /// share of the loss, Σ nll·mask / count. With `back` = (grad, W_hhᵀ) it also writes their
    /// gradient into grad (length param_count, head permuted as in [`Params`], every element
    /// overwritten).
    fn slice_pass(
        &self,
        p: &Params<'_>,
        batch: &MdnBatch<'_>,
        rows: Range<usize>,
        inv_count: f32,
        back: Option<(&mut [f32], &[f32])>,
    ) -> f64 {
        let MdnSpec {
            z_dim: d,
            action_dim: na,
            hidden: m,
            mixtures: k,
            residual,
        } = self.spec;
        let steps = batch.t;
        let bs = rows.len();
        let n = bs * steps;
        if n == 0 {
            if let Some((grad, _)) = back {
                grad.fill(0.0);
            }
            return 0.0;
        }
        let dx = d + na;
        let g4 = 4 * m;
        let hw = 3 * d * k;
        let blk = bs * m; // one step's [Bs, m] block
        let gblk = bs * g4; // one step's [Bs, 4m] block

        let mut work = self.take_work();
        let Work {
            x,
            gates,
            hs,
            cs,
            tcs,
            raw,
            dh,
            dc,
            bias,
        } = &mut work;
        // Inputs, time-major: row t·Bs + b.
        let x = sized(x, n * dx);
        for t in 0..steps {
            for bl in 0..bs {
                let src = (rows.start + bl) * steps + t;
                let row = &mut x[(t * bs + bl) * dx..(t * bs + bl + 1) * dx];
                row[..d].copy_from_slice(&batch.z[src * d..(src + 1) * d]);
                row[d..].copy_from_slice(&batch.a[src * na..(src + 1) * na]);
            }
        }

        // Gates of every step: X·W_ih for all steps in one product (the biases are added in
        // the cell, on data already in cache).
        let gates = sized(gates, n * g4);
        matmul(n, g4, dx, x, Op::N, p.w_ih, Op::N, gates, false);
        let bias = sized(bias, g4);
        for ((o, &u), &v) in bias.iter_mut().zip(p.b_ih).zip(p.b_hh) {
            *o = u + v;
        }

        // hs / cs block s holds h_{s−1} / c_{s−1}; block 0 is the zero state.
        let hs = sized(hs, (n + bs) * m);
        let cs = sized(cs, (n + bs) * m);
        let tcs = sized(tcs, n * m);
        hs[..blk].fill(0.0);
        cs[..blk].fill(0.0);
        for t in 0..steps {
            let gt = &mut gates[t * gblk..(t + 1) * gblk];
            let (h_done, h_next) = hs.split_at_mut((t + 1) * blk);
            if t > 0 {
                matmul(
                    bs,
                    g4,
                    m,
                    &h_done[t * blk..],
                    Op::N,
                    p.w_hh,
                    Op::N,
                    gt,
                    true,
                );
            }
            let (c_done, c_next) = cs.split_at_mut((t + 1) * blk);
            let c_prev = &c_done[t * blk..];
            let tc_t = &mut tcs[t * blk..(t + 1) * blk];
            for bl in 0..bs {
                let r = bl * m..(bl + 1) * m;
                cell_forward(
                    &mut gt[bl * g4..(bl + 1) * g4],
                    bias,
                    &c_prev[r.clone()],
                    &mut c_next[r.clone()],
                    &mut tc_t[r.clone()],
                    &mut h_next[r],
                );
            }
        }

        // Head for all steps in one product: raw [n, d·3K] (permuted columns).
        let h_out = &hs[blk..];
        let raw = sized(raw, n * hw);
        matmul(n, hw, m, h_out, Op::N, &p.w_head, Op::N, raw, false);

        // Loss; with a gradient wanted, raw becomes dLoss/draw in place.
        let want_grad = back.is_some();
        let mut scratch = MixScratch::new(d, k);
        let mut loss = 0f64;
        let inv_d = 1.0 / d as f32;
        for t in 0..steps {
            for bl in 0..bs {
                let src = (rows.start + bl) * steps + t;
                let mk = batch.mask[src];
                let r = t * bs + bl;
                let raw_row = &mut raw[r * hw..(r + 1) * hw];
                if mk == 0.0 {
                    raw_row.fill(0.0);
                    continue;
                }
                for (v, &b) in raw_row.iter_mut().zip(&p.b_head) {
                    *v += b;
                }
                let span = src * d..(src + 1) * d;
                let nll = scratch.row(
                    raw_row,
                    &batch.target[span.clone()],
                    residual.then(|| &batch.z[span]),
                    mk * inv_count * inv_d,
                    want_grad,
                );
                loss += f64::from(nll) * f64::from(inv_d) * f64::from(mk);
            }
        }
        let loss = loss * f64::from(inv_count);
        let Some((grad, w_hh_t)) = back else {
            self.put_work(work);
            return loss;
        };

        // Backward. Gradient buffer sections in the flat order.
        let (gw_ih, rest) = grad.split_at_mut(dx * g4);
        let (gb_ih, rest) = rest.split_at_mut(g4);
        let (gw_hh, rest) = rest.split_at_mut(m * g4);
        let (gb_hh, rest) = rest.split_at_mut(g4);
        let (gw_head, gb_head) = rest.split_at_mut(m * hw);

        // Responsibilities of far-off components underflow towards subnormals, and every
        // product that touches one is slow; gradients this small move no Adam update.
        crate::flush_tiny(raw);
        // Head: dW_head = Hᵀ·dRaw, db_head = Σ rows, dH = dRaw·W_headᵀ.
        matmul(m, hw, n, h_out, Op::T, raw, Op::N, gw_head, false);
        col_sums(raw, hw, gb_head);
        let dh = sized(dh, n * m);
        matmul(n, m, hw, raw, Op::N, &p.w_head, Op::T, dh, false);

        // Through time; dgates overwrite the activations of their step.
        let dc = sized(dc, blk);
        dc.fill(0.0);
        for t in (0..steps).rev() {
            let gt = &mut gates[t * gblk..(t + 1) * gblk];
            {
                let dh_t = &dh[t * blk..(t + 1) * blk];
                let c_prev = &cs[t * blk..(t + 1) * blk];
                let tc_t = &tcs[t * blk..(t + 1) * blk];
                for bl in 0..bs {
                    let r = bl * m..(bl + 1) * m;
                    cell_backward(
                        &mut gt[bl * g4..(bl + 1) * g4],
                        &c_prev[r.clone()],
                        &tc_t[r.clone()],
                        &dh_t[r.clone()],
                        &mut dc[r],
                    );
                }
            }
            crate::flush_tiny(gt);
            crate::flush_tiny(&mut dc[..]);
            if t > 0 {
                let dh_prev = &mut dh[(t - 1) * blk..t * blk];
                matmul(bs, m, g4, gt, Op::N, w_hh_t, Op::N, dh_prev, true);
            }
        }

        // Weights over all steps at once: dW_ih = Xᵀ·dG, dW_hh = H_prevᵀ·dG.
        matmul(dx, g4, n, x, Op::T, gates, Op::N, gw_ih, false);
        matmul(m, g4, n, &hs[..n * m], Op::T, gates, Op::N, gw_hh, false);
        col_sums(gates, g4, gb_ih);
        gb_hh.copy_from_slice(gb_ih);
        self.put_work(work);
        loss
    }

    /// A workspace from the pool (or a new, empty one).
    /// A zeroed buffer of `len` values from the pool (or a new one).
    fn take_grad(&self, len: usize) -> Vec<f32> {
        let mut v = match self.grads.lock() {
            Ok(mut pool) => match pool.iter().position(|v| v.capacity() >= len) {
                Some(i) => pool.swap_remove(i),
                None => pool.pop().unwrap_or_default(),
            },
            Err(_) => Vec::new(),
        };
        v.clear();
        v.resize(len, 0.0);
        v
    }

    /// Returns a buffer to the pool.
    fn put_grad(&self, v: Vec<f32>) {
        if let Ok(mut pool) = self.grads.lock() {
            pool.push(v);
        }
    }

    fn take_work(&self) -> Work {
        match self.work.lock() {
            Ok(mut pool) => pool.pop().unwrap_or_default(),
            Err(_) => Work::default(),
        }
    }

    /// Returns a workspace to the pool.
    fn put_work(&self, work: Work) {
        if let Ok(mut pool) = self.work.lock() {
            pool.push(work);
        }
    }
}

/// The buffers of one slice pass, kept in a pool between calls so a call neither allocates nor
/// zeroes them (≈ 5 MB per 16-sequence slice at m = 256; fresh buffers showed up as page faults
/// and memset in profiles). A pass writes every element before reading it, except the zero-state
/// blocks, which it clears.
#[derive(Default)]
struct Work {
    /// Inputs [Bs·T, d + A], time-major.
    x: Vec<f32>,
    /// Gate pre-activations → activations → gate gradients [Bs·T, 4m].
    gates: Vec<f32>,
    /// h_{t−1} for t = 0..=T [(T + 1)·Bs, m] (block 0 zero).
    hs: Vec<f32>,
    /// c_{t−1} for t = 0..=T, same layout.
    cs: Vec<f32>,
    /// tanh(c_t) [Bs·T, m].
    tcs: Vec<f32>,
    /// Head output → its gradient [Bs·T, d·3K].
    raw: Vec<f32>,
    /// dLoss/dh_t [Bs·T, m].
    dh: Vec<f32>,
    /// dLoss/dc carried back one step [Bs, m].
    dc: Vec<f32>,
    /// b_ih + b_hh \[4m\].
    bias: Vec<f32>,
}

/// The first `n` elements of `v`, grown (with zeros) when it is shorter.
fn sized(v: &mut Vec<f32>, n: usize) -> &mut [f32] {
    if v.len() < n {
        v.resize(n, 0.0);
    }
    &mut v[..n]
}

/// One LSTM cell row: `g` \[4m\] pre-activations (less `bias`) → activations σ(i), σ(f),
/// tanh(g), σ(o) in place; writes c', tanh(c') and h'. Plain zipped loops, so each vectorises.
fn cell_forward(
    g: &mut [f32],
    bias: &[f32],
    c_prev: &[f32],
    c: &mut [f32],
    tc: &mut [f32],
    h: &mut [f32],
) {
    let m = c.len();
    let (gi, rest) = g.split_at_mut(m);
    let (gf, rest) = rest.split_at_mut(m);
    let (gg, go) = rest.split_at_mut(m);
    let (bi, rest) = bias.split_at(m);
    let (bf, rest) = rest.split_at(m);
    let (bg, bo) = rest.split_at(m);
    sigmoid_in_place(gi, bi);
    sigmoid_in_place(gf, bf);
    sigmoid_in_place(go, bo);
    for (v, &b) in gg.iter_mut().zip(bg) {
        *v = tanh_fast(*v + b);
    }
    for ((((c, &cp), &i), &f), &gv) in c.iter_mut().zip(c_prev).zip(&*gi).zip(&*gf).zip(&*gg) {
        *c = f * cp + i * gv;
    }
    for (((t, h), &cv), &o) in tc.iter_mut().zip(h.iter_mut()).zip(&*c).zip(&*go) {
        *t = tanh_fast(cv);
        *h = o * *t;
    }
}

/// v ← σ(v + b), element-wise.
fn sigmoid_in_place(v: &mut [f32], b: &[f32]) {
    for (x, &b) in v.iter_mut().zip(b) {
        *x = sigmoid_fast(*x + b);
    }
}

/// One LSTM cell row backward: `g` \[4m\] activations → dLoss/dpre-activations in place; `dc`
/// holds dLoss/dc' on entry (from the next step) and dLoss/dc on exit.
fn cell_backward(g: &mut [f32], c_prev: &[f32], tc: &[f32], dh: &[f32], dc: &mut [f32]) {
    let m = dc.len();
    let (gi, rest) = g.split_at_mut(m);
    let (gf, rest) = rest.split_at_mut(m);
    let (gg, go) = rest.split_at_mut(m);
    let it = gi
        .iter_mut()
        .zip(gf.iter_mut())
        .zip(gg.iter_mut())
        .zip(go.iter_mut())
        .zip(dc.iter_mut())
        .zip(c_prev.iter().zip(tc).zip(dh));
    for (((((i, f), gv), o), dc), ((&cp, &t), &dhu)) in it {
        let (iv, fv, g_v, ov) = (*i, *f, *gv, *o);
        let dcu = *dc + dhu * ov * (1.0 - t * t);
        *i = dcu * g_v * iv * (1.0 - iv);
        *f = dcu * cp * fv * (1.0 - fv);
        *gv = dcu * iv * (1.0 - g_v * g_v);
        *o = dhu * t * ov * (1.0 - ov);
        *dc = dcu * fv;
    }
}

/// Per-thread buffers of the mixture loss, each K lanes of length d (or one lane).
struct MixScratch {
    d: usize,
    k: usize,
    /// Running max over K of the logits, then of the component log-likelihoods \[d\].
    mx: Vec<f32>,
    /// Σ_k exp(· − max) of the same \[d\].
    sum: Vec<f32>,
    /// log Σ_k exp(logit_k) \[d\].
    lse_l: Vec<f32>,
    /// 1 / Σ exp(logit − max) \[d\].
    inv_se: Vec<f32>,
    /// exp(logit − max) \[K\]\[d\].
    pi: Vec<f32>,
    /// Component log-likelihood, then exp(lp − max) \[K\]\[d\].
    lp: Vec<f32>,
    /// Standardised residual (y − μ)/σ \[K\]\[d\].
    zs: Vec<f32>,
    /// 1/σ \[K\]\[d\].
    inv: Vec<f32>,
    /// y − shift, shift = z_t (residual) or 0 \[d\].
    y: Vec<f32>,
}

impl MixScratch {
    fn new(d: usize, k: usize) -> MixScratch {
        MixScratch {
            d,
            k,
            mx: vec![0.0; d],
            sum: vec![0.0; d],
            lse_l: vec![0.0; d],
            inv_se: vec![0.0; d],
            pi: vec![0.0; k * d],
            lp: vec![0.0; k * d],
            zs: vec![0.0; k * d],
            inv: vec![0.0; k * d],
            y: vec![0.0; d],
        }
    }

    /// Σ over latent dims j of −logsumexp_k(logmix + log N) for one transition; `raw` is the
    /// permuted head row `[3][K][d]`. With `grad`, overwrites `raw` with `w`·d(that sum)/draw.
    /// Every loop runs over the d lanes, so it vectorises.
    fn row(
        &mut self,
        raw: &mut [f32],
        target: &[f32],
        base: Option<&[f32]>,
        w: f32,
        grad: bool,
    ) -> f32 {
        let (d, k) = (self.d, self.k);
        let (logits, rest) = raw.split_at_mut(k * d);
        let (mean, logstd) = rest.split_at_mut(k * d);
        match base {
            Some(b) => {
                for ((y, &t), &b) in self.y.iter_mut().zip(target).zip(b) {
                    *y = t - b;
                }
            }
            None => self.y.copy_from_slice(target),
        }
        // log-softmax of the logits
        self.mx.copy_from_slice(&logits[..d]);
        for lane in logits.chunks_exact(d).skip(1) {
            for (m, &l) in self.mx.iter_mut().zip(lane) {
                *m = m.max(l);
            }
        }
        self.sum.fill(0.0);
        for (e_lane, l_lane) in self.pi.chunks_exact_mut(d).zip(logits.chunks_exact(d)) {
            for (((e, &l), &m), s) in e_lane
                .iter_mut()
                .zip(l_lane)
                .zip(&self.mx)
                .zip(&mut self.sum)
            {
                *e = exp_fast(l - m);
                *s += *e;
            }
        }
        for (((o, r), &m), &s) in self
            .lse_l
            .iter_mut()
            .zip(self.inv_se.iter_mut())
            .zip(&self.mx)
            .zip(&self.sum)
        {
            *o = m + s.ln();
            *r = 1.0 / s;
        }
        // component log-likelihoods
        let lanes = self
            .lp
            .chunks_exact_mut(d)
            .zip(self.zs.chunks_exact_mut(d))
            .zip(self.inv.chunks_exact_mut(d))
            .zip(logits.chunks_exact(d))
            .zip(mean.chunks_exact(d).zip(logstd.chunks_exact(d)));
        for ((((lp, zs), inv), l), (mu, ls)) in lanes {
            let it = lp
                .iter_mut()
                .zip(zs.iter_mut())
                .zip(inv.iter_mut())
                .zip(l.iter().zip(mu).zip(ls))
                .zip(self.y.iter().zip(&self.lse_l));
            for ((((lp, zs), inv), ((&l, &mu), &ls)), (&y, &lse)) in it {
                let is = exp_fast(-ls);
                let z = (y - mu) * is;
                *inv = is;
                *zs = z;
                *lp = l - lse - 0.5 * z * z - ls - HALF_LN_2PI;
            }
        }
        self.mx.copy_from_slice(&self.lp[..d]);
        for lane in self.lp.chunks_exact(d).skip(1) {
            for (m, &v) in self.mx.iter_mut().zip(lane) {
                *m = m.max(v);
            }
        }
        self.sum.fill(0.0);
        for lane in self.lp.chunks_exact_mut(d) {
            for ((v, &m), s) in lane.iter_mut().zip(&self.mx).zip(&mut self.sum) {
                *v = exp_fast(*v - m);
                *s += *v;
            }
        }
        let mut total = 0f32;
        for (&m, &s) in self.mx.iter().zip(&self.sum) {
            total -= m + s.ln();
        }
        if grad {
            // sum ← 1/Σ exp(lp − max); γ = exp(lp − max)/Σ is the posterior of component k.
            for v in self.sum.iter_mut() {
                *v = 1.0 / *v;
            }
            let lanes = logits
                .chunks_exact_mut(d)
                .zip(mean.chunks_exact_mut(d))
                .zip(logstd.chunks_exact_mut(d))
                .zip(self.pi.chunks_exact(d).zip(self.lp.chunks_exact(d)))
                .zip(self.zs.chunks_exact(d).zip(self.inv.chunks_exact(d)));
            for ((((gl, gm), gs), (pi, e)), (zs, inv)) in lanes {
                let it = gl
                    .iter_mut()
                    .zip(gm.iter_mut())
                    .zip(gs.iter_mut())
                    .zip(pi.iter().zip(e))
                    .zip(zs.iter().zip(inv))
                    .zip(self.sum.iter().zip(&self.inv_se));
                for (((((gl, gm), gs), (&pi, &e)), (&z, &is)), (&rs, &rse)) in it {
                    let gamma = e * rs;
                    *gl = w * (pi * rse - gamma);
                    *gm = -w * gamma * z * is;
                    *gs = w * gamma * (1.0 - z * z);
                }
            }
        }
        total
    }
}

/// Column sums of a row-major matrix of width `cols` into `out`.
fn col_sums(a: &[f32], cols: usize, out: &mut [f32]) {
    out.fill(0.0);
    for row in a.chunks_exact(cols) {
        for (o, &v) in out.iter_mut().zip(row) {
            *o += v;
        }
    }
}

/// Lower clamp of [`exp_fast`]'s argument: e⁻⁶⁰ ≈ 8.8e-27. Mixture weights, responsibilities
/// and their products with the loss factors then stay normal floats (near e⁻⁸⁷ they reached
/// subnormals, and every FMA on a subnormal takes a microcode assist: a trained model's steps
/// were 10× slower); a term of e⁻⁶⁰ next to the leading term 1 changes no f32 sum.
const EXP_FLOOR: f32 = -60.0;

/// eˣ to about 2 ulp for x in [−60, 88] (clamped outside), branch-free so loops over it
/// vectorise (Cephes' expf: 2ⁿ · e^r with |r| ≤ ½ ln 2 and a degree-7 polynomial).
#[inline(always)]
pub fn exp_fast(x: f32) -> f32 {
    const LOG2E: f32 = std::f32::consts::LOG2_E;
    const MAGIC: f32 = 12_582_912.0; // 1.5 · 2²³: adding it rounds to an integer
    const LN2_HI: f32 = 0.693_359_4;
    const LN2_LO: f32 = -2.121_944_4e-4;
    let x = x.clamp(EXP_FLOOR, 88.0);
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
    // wrapping: a NaN argument gives garbage bits here but NaN in `er`, never a panic
    er * f32::from_bits((ni.wrapping_add(127) as u32) << 23)
}

/// σ(x) = 1 / (1 + e⁻ˣ).
#[inline(always)]
pub fn sigmoid_fast(x: f32) -> f32 {
    1.0 / (1.0 + exp_fast(-x))
}

/// tanh x = sign(x) · (1 − e^{−2|x|}) / (1 + e^{−2|x|}) (absolute error ≲ 1e-7).
#[inline(always)]
pub fn tanh_fast(x: f32) -> f32 {
    let e = exp_fast(-2.0 * x.abs());
    ((1.0 - e) / (1.0 + e)).copysign(x)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::{assert_close, rand_vec};

    /// An independent f64 reference of the loss: straight loops over the burn definitions,
    /// batch-major, no code shared with the fast path.
    fn reference_loss(spec: MdnSpec, params: &[f64], bt: (usize, usize), data: &Data) -> f64 {
        let (bsz, tsz) = bt;
        let (d, na, m, k) = (spec.z_dim, spec.action_dim, spec.hidden, spec.mixtures);
        let din = d + na;
        let hw = d * 3 * k;
        let mut off = 0;
        let mut take = |len: usize| {
            let s = &params[off..off + len];
            off += len;
            s
        };
        let w_ih = take(din * 4 * m);
        let b_ih = take(4 * m);
        let w_hh = take(m * 4 * m);
        let b_hh = take(4 * m);
        let w_hd = take(m * hw);
        let b_hd = take(hw);
        let sig = |v: f64| 1.0 / (1.0 + (-v).exp());
        let mut total = 0.0;
        let mut count = 0.0;
        for b in 0..bsz {
            let mut h = vec![0.0f64; m];
            let mut c = vec![0.0f64; m];
            for t in 0..tsz {
                let idx = b * tsz + t;
                let mut x = Vec::new();
                for j in 0..d {
                    x.push(f64::from(data.z[idx * d + j]));
                }
                for j in 0..na {
                    x.push(f64::from(data.a[idx * na + j]));
                }
                let mut gates = vec![0.0f64; 4 * m];
                for (q, gq) in gates.iter_mut().enumerate() {
                    let mut s = b_ih[q] + b_hh[q];
                    for (p, xp) in x.iter().enumerate() {
                        s += xp * w_ih[p * 4 * m + q];
                    }
                    for (p, hp) in h.iter().enumerate() {
                        s += hp * w_hh[p * 4 * m + q];
                    }
                    *gq = s;
                }
                for u in 0..m {
                    let i = sig(gates[u]);
                    let f = sig(gates[m + u]);
                    let g = gates[2 * m + u].tanh();
                    let o = sig(gates[3 * m + u]);
                    c[u] = f * c[u] + i * g;
                    h[u] = o * c[u].tanh();
                }
                let mut raw = vec![0.0f64; hw];
                for (q, rq) in raw.iter_mut().enumerate() {
                    let mut s = b_hd[q];
                    for (p, hp) in h.iter().enumerate() {
                        s += hp * w_hd[p * hw + q];
                    }
                    *rq = s;
                }
                let mut nll = 0.0;
                for j in 0..d {
                    let part = &raw[j * 3 * k..(j + 1) * 3 * k];
                    let lmax = part[..k].iter().cloned().fold(f64::MIN, f64::max);
                    let lse_l = lmax + part[..k].iter().map(|l| (l - lmax).exp()).sum::<f64>().ln();
                    let y = f64::from(data.target[idx * d + j]);
                    let mut lps = Vec::new();
                    for kk in 0..k {
                        let mut mu = part[k + kk];
                        if spec.residual {
                            mu += f64::from(data.z[idx * d + j]);
                        }
                        let ls = part[2 * k + kk];
                        let zz = (y - mu) / ls.exp();
                        let log_n = -0.5 * zz * zz - ls - 0.5 * (2.0 * std::f64::consts::PI).ln();
                        lps.push(part[kk] - lse_l + log_n);
                    }
                    let mx = lps.iter().cloned().fold(f64::MIN, f64::max);
                    let lse = mx + lps.iter().map(|v| (v - mx).exp()).sum::<f64>().ln();
                    nll -= lse;
                }
                nll /= d as f64;
                let mk = f64::from(data.mask[idx]);
                total += nll * mk;
                count += mk;
            }
        }
        total / count.max(1.0)
    }

    struct Data {
        z: Vec<f32>,
        a: Vec<f32>,
        target: Vec<f32>,
        mask: Vec<f32>,
    }

    fn data(spec: MdnSpec, b: usize, t: usize, seed: u64) -> Data {
        let mask = rand_vec(b * t, 1.0, seed + 3)
            .into_iter()
            .map(|v| if v < -0.4 { 0.0 } else { 1.0 })
            .collect();
        Data {
            z: rand_vec(b * t * spec.z_dim, 1.0, seed),
            a: rand_vec(b * t * spec.action_dim, 1.0, seed + 1),
            target: rand_vec(b * t * spec.z_dim, 1.0, seed + 2),
            mask,
        }
    }

    fn batch(data: &Data, b: usize, t: usize) -> MdnBatch<'_> {
        MdnBatch {
            b,
            t,
            z: &data.z,
            a: &data.a,
            target: &data.target,
            mask: &data.mask,
        }
    }

    fn small(residual: bool) -> MdnSpec {
        MdnSpec {
            z_dim: 3,
            action_dim: 2,
            hidden: 5,
            mixtures: 2,
            residual,
        }
    }

    /// Worst |analytic − numeric| / (|numeric| + 1e-4) over all elements, and its index.
    fn worst_rel_error(analytic: &[f32], numeric: &[f64]) -> (f64, usize) {
        let mut worst = (0.0, 0);
        for (i, (&a, &n)) in analytic.iter().zip(numeric).enumerate() {
            let e = (f64::from(a) - n).abs() / (n.abs() + 1e-4);
            if e > worst.0 {
                worst = (e, i);
            }
        }
        worst
    }

    fn numeric_grad(spec: MdnSpec, params: &[f32], bt: (usize, usize), data: &Data) -> Vec<f64> {
        let mut p64: Vec<f64> = params.iter().map(|&v| f64::from(v)).collect();
        let h = 1e-6;
        (0..p64.len())
            .map(|i| {
                let keep = p64[i];
                p64[i] = keep + h;
                let up = reference_loss(spec, &p64, bt, data);
                p64[i] = keep - h;
                let down = reference_loss(spec, &p64, bt, data);
                p64[i] = keep;
                (up - down) / (2.0 * h)
            })
            .collect()
    }

    #[test]
    fn gradient_matches_finite_differences_of_an_f64_reference() -> Result<(), KernelError> {
        let (b, t) = (3, 4);
        for residual in [false, true] {
            let spec = small(residual);
            let net = MdnNet::new(spec)?;
            let params = rand_vec(net.param_count(), 0.6, 11 + u64::from(residual));
            let data = data(spec, b, t, 21);
            assert!(data.mask.contains(&0.0) && data.mask.contains(&1.0));
            let bat = batch(&data, b, t);
            let mut grad = vec![f32::NAN; net.param_count()];
            let loss = net.loss_and_grad(&params, &bat, &mut grad)?;
            let p64: Vec<f64> = params.iter().map(|&v| f64::from(v)).collect();
            let want = reference_loss(spec, &p64, (b, t), &data);
            assert!(
                (f64::from(loss) - want).abs() <= 1e-5 * want.abs().max(1.0),
                "residual {residual}: loss {loss} vs reference {want}"
            );
            assert_eq!(net.loss(&params, &bat)?, loss, "loss() differs");
            let num = numeric_grad(spec, &params, (b, t), &data);
            let (err, at) = worst_rel_error(&grad, &num);
            let name = net
                .slots()
                .iter()
                .find(|p| p.range().contains(&at))
                .map_or("?", |p| p.name.as_str());
            assert!(
                err < 1e-3,
                "residual {residual}: grad[{at}] ({name}) {} vs numeric {} (rel {err:e})",
                grad[at],
                num[at]
            );
            // Every tensor's gradient is really exercised (not identically zero).
            for p in net.slots() {
                assert!(
                    grad[p.range()].iter().any(|v| v.abs() > 1e-4),
                    "{} gradient is all zero",
                    p.name
                );
            }
        }
        Ok(())
    }

    #[test]
    fn gradient_check_catches_a_wrong_element() -> Result<(), KernelError> {
        // The comparison above must be able to fail: one element off by 1 % is found.
        let (b, t) = (3, 4);
        let spec = small(true);
        let net = MdnNet::new(spec)?;
        let params = rand_vec(net.param_count(), 0.6, 12);
        let data = data(spec, b, t, 21);
        let mut grad = vec![0f32; net.param_count()];
        net.loss_and_grad(&params, &batch(&data, b, t), &mut grad)?;
        let num = numeric_grad(spec, &params, (b, t), &data);
        let i = num
            .iter()
            .enumerate()
            .max_by(|x, y| x.1.abs().total_cmp(&y.1.abs()))
            .map_or(0, |(i, _)| i);
        grad[i] *= 1.01;
        assert!(worst_rel_error(&grad, &num).0 > 1e-3);
        // …and so is a reference that ignores the residual flag.
        let p64: Vec<f64> = params.iter().map(|&v| f64::from(v)).collect();
        let other = reference_loss(small(false), &p64, (b, t), &data);
        let loss = net.loss(&params, &batch(&data, b, t))?;
        assert!((f64::from(loss) - other).abs() > 1e-3);
        Ok(())
    }

    #[test]
    fn splitting_the_batch_across_threads_changes_nothing() -> Result<(), KernelError> {
        let spec = MdnSpec {
            z_dim: 4,
            action_dim: 3,
            hidden: 16,
            mixtures: 3,
            residual: true,
        };
        let (b, t) = (5, 6);
        let net = MdnNet::new(spec)?;
        let params = rand_vec(net.param_count(), 0.4, 5);
        let data = data(spec, b, t, 9);
        let bat = batch(&data, b, t);
        let run = |threads: usize| -> Result<(f32, f32, Vec<f32>), KernelError> {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .map_err(|e| KernelError::Shape(e.to_string()))?;
            pool.install(|| {
                let mut g = vec![0f32; net.param_count()];
                let l = net.loss_and_grad(&params, &bat, &mut g)?;
                Ok((l, net.loss(&params, &bat)?, g))
            })
        };
        let (l1, f1, g1) = run(1)?;
        let (l2, f2, g2) = run(2)?;
        assert!((l1 - l2).abs() <= 1e-6 * l1.abs().max(1.0), "{l1} vs {l2}");
        assert!((f1 - f2).abs() <= 1e-6 * f1.abs().max(1.0), "{f1} vs {f2}");
        assert_close("grad 1 vs 2 threads", &g1, &g2, 1e-5);
        assert!(g1.iter().any(|v| v.abs() > 1e-3));
        Ok(())
    }

    #[test]
    fn reused_work_buffers_give_the_same_result_as_fresh_ones() -> Result<(), KernelError> {
        // The net keeps its buffers between calls; stale contents from a larger or different
        // batch must not leak into the next one.
        let spec = small(true);
        let used = MdnNet::new(spec)?;
        let params = rand_vec(used.param_count(), 0.6, 8);
        let big = data(spec, 6, 5, 30);
        let mut grad = vec![0f32; used.param_count()];
        used.loss_and_grad(&params, &batch(&big, 6, 5), &mut grad)?;
        used.loss(&params, &batch(&big, 6, 5))?;
        let (b, t) = (3, 4);
        let small_data = data(spec, b, t, 31);
        let mut again = vec![0f32; used.param_count()];
        let l_used = used.loss_and_grad(&params, &batch(&small_data, b, t), &mut again)?;
        let fresh = MdnNet::new(spec)?;
        let mut want = vec![0f32; fresh.param_count()];
        let l_fresh = fresh.loss_and_grad(&params, &batch(&small_data, b, t), &mut want)?;
        assert_eq!(l_used, l_fresh);
        assert_eq!(again, want);
        Ok(())
    }

    #[test]
    fn wrong_lengths_are_shape_errors_naming_the_input() -> Result<(), KernelError> {
        let spec = small(false);
        let net = MdnNet::new(spec)?;
        let (b, t) = (2, 3);
        let data = data(spec, b, t, 1);
        let params = rand_vec(net.param_count(), 0.5, 2);
        let mut grad = vec![0f32; net.param_count()];
        let short = vec![0f32; 5];
        let named = |r: Result<f32, KernelError>, what: &str| match r {
            Err(KernelError::Shape(msg)) => assert!(msg.contains(what), "{msg} lacks {what}"),
            Ok(v) => panic!("{what}: no error, loss {v}"),
        };
        let good = batch(&data, b, t);
        named(net.loss(&params[1..], &good), "params");
        named(
            net.loss_and_grad(&params, &good, &mut grad[1..]),
            "grad has",
        );
        named(net.loss(&params, &MdnBatch { z: &short, ..good }), "z has");
        named(net.loss(&params, &MdnBatch { a: &short, ..good }), "a has");
        named(
            net.loss(
                &params,
                &MdnBatch {
                    target: &short,
                    ..good
                },
            ),
            "target has",
        );
        named(
            net.loss_and_grad(
                &params,
                &MdnBatch {
                    mask: &short,
                    ..good
                },
                &mut grad,
            ),
            "mask has",
        );
        named(net.loss(&params, &MdnBatch { t: 4, ..good }), "z has");
        named(
            net.loss(
                &params,
                &MdnBatch {
                    b: usize::MAX,
                    ..good
                },
            ),
            "z has",
        );
        let bad = MdnNet::new(MdnSpec { hidden: 0, ..spec });
        assert!(matches!(bad, Err(KernelError::Shape(_))));
        let huge = MdnNet::new(MdnSpec {
            hidden: usize::MAX / 8,
            ..spec
        });
        assert!(matches!(huge, Err(KernelError::Shape(_))));
        let huge = MdnNet::new(MdnSpec {
            mixtures: usize::MAX,
            ..spec
        });
        assert!(matches!(huge, Err(KernelError::Shape(_))));
        Ok(())
    }

    #[test]
    fn parameter_layout_is_burns_order_and_covers_the_vector() -> Result<(), KernelError> {
        let net = MdnNet::new(MdnSpec {
            z_dim: 32,
            action_dim: 3,
            hidden: 256,
            mixtures: 5,
            residual: false,
        })?;
        let shapes: Vec<(&str, Vec<usize>)> = net
            .slots()
            .iter()
            .map(|p| (p.name.as_str(), p.shape.clone()))
            .collect();
        assert_eq!(
            shapes,
            vec![
                ("lstm_ih.weight", vec![35, 1024]),
                ("lstm_ih.bias", vec![1024]),
                ("lstm_hh.weight", vec![256, 1024]),
                ("lstm_hh.bias", vec![1024]),
                ("head.weight", vec![256, 480]),
                ("head.bias", vec![480]),
            ]
        );
        let mut next = 0;
        for p in net.slots() {
            assert_eq!(p.offset, next, "{} offset", p.name);
            next += p.len();
        }
        assert_eq!(next, net.param_count());
        assert_eq!(
            net.tensor("lstm_hh.bias").map(|p| p.offset),
            Some(36 * 1024 + 256 * 1024)
        );
        assert!(net.tensor("lstm.weight").is_none());
        Ok(())
    }

    #[test]
    fn all_padding_gives_zero_loss_and_zero_gradient() -> Result<(), KernelError> {
        let spec = small(true);
        let net = MdnNet::new(spec)?;
        let (b, t) = (2, 3);
        let mut data = data(spec, b, t, 4);
        data.mask.fill(0.0);
        let params = rand_vec(net.param_count(), 0.5, 3);
        let mut grad = vec![1f32; net.param_count()];
        assert_eq!(
            net.loss_and_grad(&params, &batch(&data, b, t), &mut grad)?,
            0.0
        );
        assert!(grad.iter().all(|&v| v == 0.0));
        // An empty batch too.
        let empty = MdnBatch {
            b: 0,
            t: 3,
            z: &[],
            a: &[],
            target: &[],
            mask: &[],
        };
        assert_eq!(net.loss_and_grad(&params, &empty, &mut grad)?, 0.0);
        assert!(grad.iter().all(|&v| v == 0.0));
        Ok(())
    }

    #[test]
    fn non_finite_data_gives_a_non_finite_loss_not_a_panic() -> Result<(), KernelError> {
        let spec = small(true);
        let net = MdnNet::new(spec)?;
        let (b, t) = (2, 3);
        let mut data = data(spec, b, t, 6);
        data.mask.fill(1.0);
        data.z[4] = f32::NAN;
        data.target[1] = f32::INFINITY;
        let params = rand_vec(net.param_count(), 0.5, 7);
        let mut grad = vec![0f32; net.param_count()];
        let loss = net.loss_and_grad(&params, &batch(&data, b, t), &mut grad)?;
        assert!(!loss.is_finite());
        assert!(!net.loss(&params, &batch(&data, b, t))?.is_finite());
        Ok(())
    }

    #[test]
    fn fast_exp_sigmoid_and_tanh_match_f64() {
        let mut worst = [0f64; 3];
        for i in 0..=200_000 {
            let x = -100.0 + i as f32 * 1e-3;
            let x64 = f64::from(x);
            let e = x64.exp();
            if (EXP_FLOOR..=88.0).contains(&x) {
                let rel = (f64::from(exp_fast(x)) - e).abs() / e;
                worst[0] = worst[0].max(rel);
            }
            let s = 1.0 / (1.0 + (-x64).exp());
            worst[1] = worst[1].max((f64::from(sigmoid_fast(x)) - s).abs());
            worst[2] = worst[2].max((f64::from(tanh_fast(x)) - x64.tanh()).abs());
        }
        assert!(worst[0] < 3e-7, "exp rel {}", worst[0]);
        assert!(worst[1] < 2e-7, "sigmoid abs {}", worst[1]);
        assert!(worst[2] < 3e-7, "tanh abs {}", worst[2]);
        // Outside the range the argument is clamped: finite, no NaN, saturating ends.
        assert_eq!(exp_fast(-1000.0), exp_fast(EXP_FLOOR));
        assert!(
            exp_fast(-1000.0) > 1e-27,
            "the floor keeps products far from subnormal"
        );
        assert!(exp_fast(1000.0).is_finite());
        assert_eq!(tanh_fast(-50.0), -1.0);
        assert_eq!(tanh_fast(50.0), 1.0);
        assert_eq!(sigmoid_fast(200.0), 1.0);
        assert!((0.0..1e-30).contains(&sigmoid_fast(-200.0)));
    }
}
