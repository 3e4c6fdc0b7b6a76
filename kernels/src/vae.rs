//! The world model's VAE: loss and gradient of one training batch, computed directly.
//!
//! Same network and loss as `dropj-world-model`'s burn `Vae`: encoder convolutions (ReLU),
//! linear μ and log σ² heads, z = μ + exp(½ log σ²)·ε, a linear decoder input reshaped to
//! (C, H, W), transposed convolutions (ReLU, the last a sigmoid clamped to [1e-8, 1 − 1e-8]);
//! loss = batch mean of the per-image summed squared error plus the batch mean of
//! max(KL_i, floor). Activations are kept channel-major (`[C, N, H, W]`, see [`crate::conv`]),
//! so each layer of each thread's slice of the batch is one matrix product forward and two
//! backward.

use rayon::prelude::*;

use crate::KernelError;
use crate::conv::{Geom, col2im, im2col};
use crate::linalg::{Op, matmul};

/// One convolution or transposed-convolution layer (square kernel).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvLayer {
    /// Output channels.
    pub out_channels: usize,
    /// Kernel side.
    pub kernel: usize,
    /// Stride.
    pub stride: usize,
    /// Zero padding on each side.
    pub padding: usize,
}

/// The VAE's architecture.
#[derive(Debug, Clone, PartialEq)]
pub struct VaeSpec {
    /// Frames are `input_size_px`² RGB.
    pub input_size_px: usize,
    /// Latent dimension d.
    pub z_dim: usize,
    /// Encoder convolutions (3 input channels).
    pub encoder: Vec<ConvLayer>,
    /// Decoder input shape (C, H, W) the linear layer's output is reshaped to.
    pub decoder_input_chw: [usize; 3],
    /// Decoder transposed convolutions; the last outputs 3 × input².
    pub decoder: Vec<ConvLayer>,
    /// Free-bits floor of the per-sample KL, in nats.
    pub kl_floor_nats: f32,
    /// Weight of each pixel's squared error (row-major, `input_size_px`², the same for the
    /// three channels); empty: every pixel 1, the original loss.
    pub pixel_weight: Vec<f32>,
    /// An extra loss on the error's fine detail (none: the original loss).
    pub detail: Option<DetailLoss>,
}

/// `weight · Σ (e − box_k(e))²` per channel, e the reconstruction error and `box_k` the mean
/// over a k×k window (zero outside the frame, always divided by k², so the operator is
/// symmetric): squared error on what a k-pixel blur removes, edges and low-contrast texture
/// that the plain squared error weighs too little to be learnt early.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct DetailLoss {
    /// Odd window side k in pixels.
    pub kernel: usize,
    /// Weight of the term.
    pub weight: f32,
}

/// `out = src − box_k(src)` over one `side`² plane (see [`DetailLoss`]), with `tmp` as scratch.
pub fn high_pass(src: &[f32], side: usize, k: usize, tmp: &mut Vec<f32>, out: &mut [f32]) {
    let r = k / 2;
    let inv = 1.0 / (k * k) as f32;
    tmp.clear();
    tmp.resize(side * side, 0.0);
    // Horizontal window sums, then vertical ones: O(side²) for any k.
    for y in 0..side {
        let row = &src[y * side..(y + 1) * side];
        let mut acc: f32 = row[..r.min(side)].iter().sum();
        for x in 0..side {
            if x + r < side {
                acc += row[x + r];
            }
            tmp[y * side + x] = acc;
            if x >= r {
                acc -= row[x - r];
            }
        }
    }
    for x in 0..side {
        let mut acc: f32 = (0..r.min(side)).map(|y| tmp[y * side + x]).sum();
        for y in 0..side {
            if y + r < side {
                acc += tmp[(y + r) * side + x];
            }
            out[y * side + x] = src[y * side + x] - acc * inv;
            if y >= r {
                acc -= tmp[(y - r) * side + x];
            }
        }
    }
}

pub use crate::Slot;

#[derive(Debug, Clone)]
struct Layer {
    /// im2col geometry on the larger image (conv input, transposed-conv output).
    geom: Geom,
    c_in: usize,
    c_out: usize,
    w_off: usize,
    b_off: usize,
    /// Spatial positions per image of the layer's input and output.
    in_pos: usize,
    out_pos: usize,
}

#[derive(Debug, Clone, Copy)]
struct Dense {
    d_in: usize,
    d_out: usize,
    w_off: usize,
    b_off: usize,
}

/// A VAE ready to compute losses and gradients of batches.
#[derive(Debug, Clone)]
pub struct VaeNet {
    spec: VaeSpec,
    enc: Vec<Layer>,
    dec: Vec<Layer>,
    fc_mu: Dense,
    fc_lv: Dense,
    dec_fc: Dense,
    slots: Vec<Slot>,
    n_params: usize,
}

/// Batch means of the loss terms.
#[derive(Debug, Clone, Copy, PartialEq, Default)]
pub struct VaeLossValue {
    /// Reconstruction SSE + floored KL.
    pub total: f32,
    /// Per-image summed squared error.
    pub recon_sse: f32,
    /// KL before the floor.
    pub kl: f32,
}

/// Reusable per-thread buffers (keeps a step from re-faulting ~100 MB of fresh pages).
#[derive(Debug, Default)]
pub struct VaeScratch {
    threads: Vec<ThreadBufs>,
}

#[derive(Debug, Default)]
struct ThreadBufs {
    /// Encoder: acts[l] is layer l's input (CNHW), acts[L] the encoder output.
    enc_acts: Vec<Vec<f32>>,
    enc_cols: Vec<Vec<f32>>,
    /// Decoder: acts[l] is layer l's input, acts[L] the sigmoid output.
    dec_acts: Vec<Vec<f32>>,
    flat: Vec<f32>,
    mu: Vec<f32>,
    lv: Vec<f32>,
    z: Vec<f32>,
    dec_in: Vec<f32>,
    /// Decoder column matrices (forward, then reused for the backward im2col), per layer.
    dec_cols: Vec<Vec<f32>>,
    /// Encoder backward column gradients, per layer.
    enc_dcols: Vec<Vec<f32>>,
    /// Gradients w.r.t. the pre-activations of dec_acts / enc_acts, per level.
    dec_d: Vec<Vec<f32>>,
    enc_d: Vec<Vec<f32>>,
    /// d(loss)/d(pre-sigmoid output).
    da: Vec<f32>,
    small: Vec<f32>,
    dflat: Vec<f32>,
    dz: Vec<f32>,
    dmu: Vec<f32>,
    dlv: Vec<f32>,
    grad: Vec<f32>,
}

/// Sets the length to `n` keeping stale contents (for buffers the next op overwrites whole).
fn reuse(v: &mut Vec<f32>, n: usize) {
    if v.len() < n {
        v.resize(n, 0.0);
    } else {
        v.truncate(n);
    }
}

/// Sets the length to `n`, all zeros (for buffers that are accumulated into).
fn zeroed(v: &mut Vec<f32>, n: usize) {
    reuse(v, n);
    v.fill(0.0);
}

impl VaeNet {
    /// Lays out the parameters of `spec`, or names the layer that does not fit.
    pub fn new(spec: VaeSpec) -> Result<VaeNet, KernelError> {
        let shape = |m: String| KernelError::Shape(m);
        if spec.encoder.is_empty() || spec.decoder.is_empty() || spec.z_dim == 0 {
            return Err(shape(format!(
                "the kernels need at least one encoder and one decoder layer and d ≥ 1 \
                 (got {} encoder, {} decoder layers, d = {}); train this architecture with \
                 --engine burn",
                spec.encoder.len(),
                spec.decoder.len(),
                spec.z_dim
            )));
        }
        if spec.input_size_px == 0 || spec.input_size_px > 4096 {
            return Err(shape(format!(
                "input size {} px is outside 1..=4096",
                spec.input_size_px
            )));
        }
        let hw = spec.input_size_px * spec.input_size_px;
        if !spec.pixel_weight.is_empty() && spec.pixel_weight.len() != hw {
            return Err(shape(format!(
                "pixel weights: {} values for {} pixels",
                spec.pixel_weight.len(),
                hw
            )));
        }
        if let Some(d) = spec.detail
            && (d.kernel % 2 == 0
                || d.kernel >= spec.input_size_px
                || !d.weight.is_finite()
                || d.weight < 0.0)
        {
            return Err(shape(format!(
                "detail loss: window {} px (must be odd and below the frame's {} px), weight {} \
                 (must be at least 0)",
                d.kernel, spec.input_size_px, d.weight
            )));
        }
        let mut slots = Vec::new();
        let mut off = 0;
        let mut push = |name: String, shape: Vec<usize>| {
            let s = Slot {
                name,
                offset: off,
                shape,
            };
            off += s.len();
            let o = s.offset;
            slots.push(s);
            o
        };
        let (mut c, mut side) = (3, spec.input_size_px);
        let mut enc = Vec::new();
        for (i, l) in spec.encoder.iter().enumerate() {
            let geom = Geom::new(c, side, side, l.kernel, l.stride, l.padding)
                .filter(|g| g.ho > 0)
                .ok_or_else(|| shape(format!("encoder layer {i} has no output for {side} px")))?;
            let w_off = push(
                format!("encoder.{i}.weight"),
                vec![l.out_channels, c, l.kernel, l.kernel],
            );
            let b_off = push(format!("encoder.{i}.bias"), vec![l.out_channels]);
            enc.push(Layer {
                geom,
                c_in: c,
                c_out: l.out_channels,
                w_off,
                b_off,
                in_pos: side * side,
                out_pos: geom.out_positions(),
            });
            c = l.out_channels;
            side = geom.ho;
        }
        let flat = c * side * side;
        let d = spec.z_dim;
        let mut dense = |name: &str, d_in: usize, d_out: usize| Dense {
            d_in,
            d_out,
            w_off: push(format!("{name}.weight"), vec![d_in, d_out]),
            b_off: push(format!("{name}.bias"), vec![d_out]),
        };
        let fc_mu = dense("fc_mu", flat, d);
        let fc_lv = dense("fc_log_var", flat, d);
        let [dc, dh, dw] = spec.decoder_input_chw;
        if dh != dw {
            return Err(shape("decoder input must be square".into()));
        }
        let dec_fc = dense("dec_fc", d, dc * dh * dw);
        let (mut c, mut side) = (dc, dh);
        let mut dec = Vec::new();
        for (i, l) in spec.decoder.iter().enumerate() {
            let out_side = ((side.max(1) - 1) * l.stride + l.kernel)
                .checked_sub(2 * l.padding)
                .filter(|&v| v > 0)
                .ok_or_else(|| shape(format!("decoder layer {i} has no output")))?;
            let geom = Geom::new(
                l.out_channels,
                out_side,
                out_side,
                l.kernel,
                l.stride,
                l.padding,
            )
            .filter(|g| g.ho == side && g.wo == side)
            .ok_or_else(|| shape(format!("decoder layer {i}: geometry does not invert")))?;
            let w_off = push(
                format!("decoder.{i}.weight"),
                vec![c, l.out_channels, l.kernel, l.kernel],
            );
            let b_off = push(format!("decoder.{i}.bias"), vec![l.out_channels]);
            dec.push(Layer {
                geom,
                c_in: c,
                c_out: l.out_channels,
                w_off,
                b_off,
                in_pos: side * side,
                out_pos: out_side * out_side,
            });
            c = l.out_channels;
            side = out_side;
        }
        if c != 3 || side != spec.input_size_px || dec.is_empty() {
            return Err(shape(format!(
                "decoder outputs {c}×{side}×{side}, expected 3×{0}×{0}",
                spec.input_size_px
            )));
        }
        Ok(VaeNet {
            spec,
            enc,
            dec,
            fc_mu,
            fc_lv,
            dec_fc,
            slots,
            n_params: off,
        })
    }

    /// Total parameter count.
    pub fn param_count(&self) -> usize {
        self.n_params
    }

    /// Named parameter tensors in flat order.
    pub fn slots(&self) -> &[Slot] {
        &self.slots
    }

    /// The architecture.
    pub fn spec(&self) -> &VaeSpec {
        &self.spec
    }

    /// Loss of a batch and its gradient.
    ///
    /// `x`: `n` frames NCHW in [0, 1]; `eps`: `n × d` standard-normal draws of the
    /// reparameterisation; `grad` (length [`VaeNet::param_count`]) is overwritten with
    /// dLoss/dparams. The batch is split across the current rayon pool.
    pub fn loss_and_grad(
        &self,
        params: &[f32],
        x: &[f32],
        eps: &[f32],
        grad: &mut [f32],
        scratch: &mut VaeScratch,
    ) -> Result<VaeLossValue, KernelError> {
        self.run(params, x, eps, Some(grad), scratch)
    }

    /// Loss of a batch without the gradient.
    pub fn loss(
        &self,
        params: &[f32],
        x: &[f32],
        eps: &[f32],
        scratch: &mut VaeScratch,
    ) -> Result<VaeLossValue, KernelError> {
        self.run(params, x, eps, None, scratch)
    }

    fn run(
        &self,
        params: &[f32],
        x: &[f32],
        eps: &[f32],
        grad: Option<&mut [f32]>,
        scratch: &mut VaeScratch,
    ) -> Result<VaeLossValue, KernelError> {
        let img = 3 * self.spec.input_size_px * self.spec.input_size_px;
        let d = self.spec.z_dim;
        if params.len() != self.n_params {
            return Err(KernelError::Shape(format!(
                "params: {} values, the network has {}",
                params.len(),
                self.n_params
            )));
        }
        if x.is_empty() || !x.len().is_multiple_of(img) {
            return Err(KernelError::Shape(format!(
                "frames: {} values is not a whole number of 3×{px}×{px} frames",
                x.len(),
                px = self.spec.input_size_px
            )));
        }
        let n = x.len() / img;
        if eps.len() != n * d {
            return Err(KernelError::Shape(format!(
                "eps: {} values, expected {n}×{d}",
                eps.len()
            )));
        }
        if let Some(g) = &grad
            && g.len() != self.n_params
        {
            return Err(KernelError::Shape(format!(
                "grad: {} values, the network has {}",
                g.len(),
                self.n_params
            )));
        }
        let want_grad = grad.is_some();
        let ranges = crate::split_ranges(n, rayon::current_num_threads());
        scratch
            .threads
            .resize_with(ranges.len(), ThreadBufs::default);
        let inv_n = 1.0 / n as f32;
        let sums: Vec<[f64; 3]> = ranges
            .par_iter()
            .zip(scratch.threads.par_iter_mut())
            .map(|(r, bufs)| {
                self.slice(
                    params,
                    &x[r.start * img..r.end * img],
                    &eps[r.start * d..r.end * d],
                    inv_n,
                    want_grad,
                    bufs,
                )
            })
            .collect();
        if let Some(g) = grad {
            // Sum of the threads' gradients, in thread order, chunked over the pool.
            const CHUNK: usize = 1 << 16;
            let used = &scratch.threads[..ranges.len()];
            g.par_chunks_mut(CHUNK).enumerate().for_each(|(i, out)| {
                let span = i * CHUNK..i * CHUNK + out.len();
                out.copy_from_slice(&used[0].grad[span.clone()]);
                for t in &used[1..] {
                    for (a, b) in out.iter_mut().zip(&t.grad[span.clone()]) {
                        *a += b;
                    }
                }
            });
        }
        let tot = sums
            .iter()
            .fold([0f64; 3], |a, s| [a[0] + s[0], a[1] + s[1], a[2] + s[2]]);
        Ok(VaeLossValue {
            total: (tot[0] / n as f64) as f32,
            recon_sse: (tot[1] / n as f64) as f32,
            kl: (tot[2] / n as f64) as f32,
        })
    }

    /// Forward (and backward) of `ns` samples on this thread; returns the sums over the slice
    /// of (total, SSE, KL); the gradient (already scaled by `inv_n`) lands in `b.grad`.
    fn slice(
        &self,
        p: &[f32],
        x: &[f32],
        eps: &[f32],
        inv_n: f32,
        want_grad: bool,
        b: &mut ThreadBufs,
    ) -> [f64; 3] {
        let ns = eps.len() / self.spec.z_dim;
        b.enc_acts.resize_with(self.enc.len() + 1, Vec::new);
        b.enc_cols.resize_with(self.enc.len(), Vec::new);
        b.dec_acts.resize_with(self.dec.len() + 1, Vec::new);

        self.encode(p, x, ns, b);
        let kl_i = self.sample_latent(p, eps, ns, b);
        self.decode(p, ns, b);
        let sse_i = self.reconstruction_error(x, ns, inv_n, want_grad, b);
        let sums = self.loss_sums(&sse_i, &kl_i);
        if !want_grad {
            return sums;
        }

        // ---- backward. Every buffer has one size for the life of the scratch (one per layer),
        // so after the first step nothing is allocated or zero-filled needlessly.
        // A confident black pixel has d(loss)/d(pre-sigmoid) ∝ y² ≈ 0: flush what would be
        // subnormal before it enters the products (see `crate::flush_tiny`).
        crate::flush_tiny(&mut b.da);
        reuse(&mut b.grad, self.n_params);
        self.decoder_backward(p, ns, b);
        self.latent_backward(p, eps, ns, inv_n, &kl_i, b);
        self.encoder_backward(p, ns, b);
        sums
    }

    /// Encoder forward: the input NCHW → CNHW into `enc_acts[0]`, then each convolution
    /// (ReLU) from `enc_acts[l]` into `enc_acts[l + 1]`, its columns kept in `enc_cols[l]`.
    fn encode(&self, p: &[f32], x: &[f32], ns: usize, b: &mut ThreadBufs) {
        let side = self.spec.input_size_px;
        let hw = side * side;
        reuse(&mut b.enc_acts[0], 3 * ns * hw);
        for s in 0..ns {
            for c in 0..3 {
                b.enc_acts[0][(c * ns + s) * hw..(c * ns + s + 1) * hw]
                    .copy_from_slice(&x[(s * 3 + c) * hw..(s * 3 + c + 1) * hw]);
            }
        }
        for (l, layer) in self.enc.iter().enumerate() {
            let g = &layer.geom;
            let (k_rows, cols_n) = (g.rows(), ns * layer.out_pos);
            reuse(&mut b.enc_cols[l], k_rows * cols_n);
            im2col(g, ns, &b.enc_acts[l], &mut b.enc_cols[l]);
            let mut out = std::mem::take(&mut b.enc_acts[l + 1]);
            reuse(&mut out, layer.c_out * cols_n);
            let w = &p[layer.w_off..layer.w_off + layer.c_out * k_rows];
            matmul(
                layer.c_out,
                cols_n,
                k_rows,
                w,
                Op::N,
                &b.enc_cols[l],
                Op::N,
                &mut out,
                false,
            );
            bias_act(
                &mut out,
                &p[layer.b_off..layer.b_off + layer.c_out],
                cols_n,
                Act::Relu,
            );
            b.enc_acts[l + 1] = out;
        }
    }

    /// The encoder output flattened CNHW `[C, ns, P]` → `[ns, C·P]` into `flat`, the μ and
    /// log σ² heads, and z = μ + exp(½ log σ²)·ε; returns each sample's KL (before the floor).
    fn sample_latent(&self, p: &[f32], eps: &[f32], ns: usize, b: &mut ThreadBufs) -> Vec<f32> {
        let d = self.spec.z_dim;
        let last = &self.enc[self.enc.len() - 1];
        let (fc, fp) = (last.c_out, last.out_pos);
        reuse(&mut b.flat, ns * fc * fp);
        cnhw_to_rows(&b.enc_acts[self.enc.len()], fc, ns, fp, &mut b.flat);
        dense_fwd(&self.fc_mu, p, &b.flat, ns, &mut b.mu);
        dense_fwd(&self.fc_lv, p, &b.flat, ns, &mut b.lv);
        reuse(&mut b.z, ns * d);
        let mut kl_i = vec![0f32; ns];
        for s in 0..ns {
            let mut kl = 0f32;
            for j in 0..d {
                let (m, lv) = (b.mu[s * d + j], b.lv[s * d + j]);
                b.z[s * d + j] = m + (0.5 * lv).exp() * eps[s * d + j];
                kl += 1.0 + lv - m * m - lv.exp();
            }
            kl_i[s] = -0.5 * kl;
        }
        kl_i
    }

    /// Decoder forward: the linear layer from z, reshaped to CNHW into `dec_acts[0]`, then
    /// each transposed convolution (ReLU, the last a sigmoid) into `dec_acts[l + 1]`.
    fn decode(&self, p: &[f32], ns: usize, b: &mut ThreadBufs) {
        let nd = self.dec.len();
        dense_fwd(&self.dec_fc, p, &b.z, ns, &mut b.dec_in);
        let [dc, dh, dw] = self.spec.decoder_input_chw;
        reuse(&mut b.dec_acts[0], ns * dc * dh * dw);
        rows_to_cnhw(&b.dec_in, dc, ns, dh * dw, &mut b.dec_acts[0]);
        for (l, layer) in self.dec.iter().enumerate() {
            let g = &layer.geom;
            let (k_rows, cols_n) = (g.rows(), ns * layer.in_pos);
            b.dec_cols.resize_with(nd, Vec::new);
            let cols = &mut b.dec_cols[l];
            reuse(cols, k_rows * cols_n);
            let w = &p[layer.w_off..layer.w_off + layer.c_in * k_rows];
            matmul(
                k_rows,
                cols_n,
                layer.c_in,
                w,
                Op::T,
                &b.dec_acts[l],
                Op::N,
                cols,
                false,
            );
            let mut out = std::mem::take(&mut b.dec_acts[l + 1]);
            zeroed(&mut out, layer.c_out * ns * layer.out_pos);
            col2im(g, ns, cols, &mut out);
            let act = if l + 1 == nd { Act::Sigmoid } else { Act::Relu };
            bias_act(
                &mut out,
                &p[layer.b_off..layer.b_off + layer.c_out],
                ns * layer.out_pos,
                act,
            );
            b.dec_acts[l + 1] = out;
        }
    }

    /// Each sample's reconstruction error (weighted squared error, plus the detail term when
    /// the spec has one) of the decoder output against `x`; with `want_grad` also
    /// d(loss)/d(pre-sigmoid) into `da`.
    fn reconstruction_error(
        &self,
        x: &[f32],
        ns: usize,
        inv_n: f32,
        want_grad: bool,
        b: &mut ThreadBufs,
    ) -> Vec<f64> {
        let side = self.spec.input_size_px;
        let hw = side * side;
        let mut sse_i = vec![0f64; ns];
        let y = &b.dec_acts[self.dec.len()];
        if want_grad {
            reuse(&mut b.da, y.len());
        }
        let detail = self.spec.detail.filter(|d| d.weight > 0.0);
        let pw = &self.spec.pixel_weight;
        let mut plane = vec![0f32; if detail.is_some() { hw } else { 0 }];
        let mut hp = plane.clone();
        let mut hp2 = plane.clone();
        let mut tmp = Vec::new();
        for c in 0..3 {
            for (s, sse) in sse_i.iter_mut().enumerate() {
                let base = (c * ns + s) * hw;
                let xs = &x[(s * 3 + c) * hw..(s * 3 + c + 1) * hw];
                let mut acc = 0f64;
                for (i, &xv) in xs.iter().enumerate() {
                    let yv = y[base + i];
                    let r = yv.clamp(1e-8, 1.0 - 1e-8);
                    let diff = r - xv;
                    let wt = if pw.is_empty() { 1.0 } else { pw[i] };
                    acc += (wt * diff * diff) as f64;
                    if want_grad {
                        let pass = if (1e-8..=1.0 - 1e-8).contains(&yv) {
                            1.0
                        } else {
                            0.0
                        };
                        b.da[base + i] = 2.0 * wt * diff * inv_n * pass * yv * (1.0 - yv);
                    }
                    if detail.is_some() {
                        plane[i] = diff;
                    }
                }
                if let Some(d) = detail {
                    // λ‖H e‖² with H = I − box symmetric: its gradient is 2λ·H(H e).
                    high_pass(&plane, side, d.kernel, &mut tmp, &mut hp);
                    acc += d.weight as f64 * hp.iter().map(|&v| (v * v) as f64).sum::<f64>();
                    if want_grad {
                        high_pass(&hp, side, d.kernel, &mut tmp, &mut hp2);
                        for (i, &g) in hp2.iter().enumerate() {
                            let yv = y[base + i];
                            if (1e-8..=1.0 - 1e-8).contains(&yv) {
                                b.da[base + i] += 2.0 * d.weight * g * inv_n * yv * (1.0 - yv);
                            }
                        }
                    }
                }
                *sse += acc;
            }
        }
        sse_i
    }

    /// The slice's sums of (SSE + floored KL, SSE, KL).
    fn loss_sums(&self, sse_i: &[f64], kl_i: &[f32]) -> [f64; 3] {
        let floor = self.spec.kl_floor_nats;
        let mut sums = [0f64; 3];
        for (&sse, &kl) in sse_i.iter().zip(kl_i) {
            sums[0] += sse + kl.max(floor) as f64;
            sums[1] += sse;
            sums[2] += kl as f64;
        }
        sums
    }

    /// Decoder backward, from `da` (d(loss)/d(pre-sigmoid)) down to `dec_d[0]`, d(dec_fc
    /// output) in CNHW; the decoder's weight and bias gradients into `grad`.
    fn decoder_backward(&self, p: &[f32], ns: usize, b: &mut ThreadBufs) {
        let nd = self.dec.len();
        let grad = &mut b.grad;
        // dec_d[i]: d(pre-activation) of dec_acts[i]; dec_d[nd] came from the loss (da).
        b.dec_d.resize_with(nd + 1, Vec::new);
        b.dec_cols.resize_with(nd, Vec::new);
        std::mem::swap(&mut b.dec_d[nd], &mut b.da);
        for (l, layer) in self.dec.iter().enumerate().rev() {
            let g = &layer.geom;
            let (k_rows, cols_n) = (g.rows(), ns * layer.in_pos);
            let (lower, upper) = b.dec_d.split_at_mut(l + 1);
            let (da, dx) = (&upper[0], &mut lower[l]);
            bias_grad(
                da,
                layer.c_out,
                ns * layer.out_pos,
                &mut grad[layer.b_off..],
            );
            let cols = &mut b.dec_cols[l];
            reuse(cols, k_rows * cols_n);
            im2col(g, ns, da, cols);
            let (w_off, wl) = (layer.w_off, layer.c_in * k_rows);
            matmul(
                layer.c_in,
                k_rows,
                cols_n,
                &b.dec_acts[l],
                Op::N,
                cols,
                Op::T,
                &mut grad[w_off..w_off + wl],
                false,
            );
            reuse(dx, layer.c_in * cols_n);
            matmul(
                layer.c_in,
                cols_n,
                k_rows,
                &p[w_off..w_off + wl],
                Op::N,
                cols,
                Op::N,
                dx,
                false,
            );
            if l > 0 {
                relu_mask(dx, &b.dec_acts[l]);
            }
            crate::flush_tiny(dx);
        }
        std::mem::swap(&mut b.dec_d[nd], &mut b.da);
    }

    /// Backward through the latent: `dec_d[0]` → rows, the decoder's linear layer (dz), the
    /// reparameterisation and the floored KL (dμ, d log σ²), then the two heads into `dflat`.
    fn latent_backward(
        &self,
        p: &[f32],
        eps: &[f32],
        ns: usize,
        inv_n: f32,
        kl_i: &[f32],
        b: &mut ThreadBufs,
    ) {
        let d = self.spec.z_dim;
        let floor = self.spec.kl_floor_nats;
        let [dc, dh, dw] = self.spec.decoder_input_chw;
        let last = &self.enc[self.enc.len() - 1];
        let (fc, fp) = (last.c_out, last.out_pos);
        let grad = &mut b.grad;
        // dec_d[0] = d(dec_fc output) in CNHW → rows
        reuse(&mut b.small, ns * dc * dh * dw);
        cnhw_to_rows(&b.dec_d[0], dc, ns, dh * dw, &mut b.small);
        reuse(&mut b.dz, ns * d);
        dense_bwd(&self.dec_fc, p, &b.z, &b.small, ns, grad, &mut b.dz, false);
        reuse(&mut b.dmu, ns * d);
        reuse(&mut b.dlv, ns * d);
        for (s, &kl) in kl_i.iter().enumerate() {
            let active = kl > floor;
            for j in 0..d {
                let i = s * d + j;
                let (m, lv) = (b.mu[i], b.lv[i]);
                let sd = (0.5 * lv).exp();
                b.dmu[i] = b.dz[i];
                b.dlv[i] = b.dz[i] * eps[i] * 0.5 * sd;
                if active {
                    b.dmu[i] += m * inv_n;
                    b.dlv[i] += 0.5 * (lv.exp() - 1.0) * inv_n;
                }
            }
        }
        reuse(&mut b.dflat, ns * fc * fp);
        dense_bwd(
            &self.fc_mu,
            p,
            &b.flat,
            &b.dmu,
            ns,
            grad,
            &mut b.dflat,
            false,
        );
        dense_bwd(
            &self.fc_lv,
            p,
            &b.flat,
            &b.dlv,
            ns,
            grad,
            &mut b.dflat,
            true,
        );
    }

    /// Encoder backward, from `dflat` (back to CNHW, through the last ReLU) down to the first
    /// layer; the encoder's weight and bias gradients into `grad`.
    fn encoder_backward(&self, p: &[f32], ns: usize, b: &mut ThreadBufs) {
        let ne = self.enc.len();
        let last = &self.enc[ne - 1];
        let (fc, fp) = (last.c_out, last.out_pos);
        let grad = &mut b.grad;
        // enc_d[i]: d(pre-activation) of enc_acts[i] (i ≥ 1).
        b.enc_d.resize_with(ne + 1, Vec::new);
        b.enc_dcols.resize_with(ne, Vec::new);
        reuse(&mut b.enc_d[ne], fc * ns * fp);
        rows_to_cnhw(&b.dflat, fc, ns, fp, &mut b.enc_d[ne]);
        relu_mask(&mut b.enc_d[ne], &b.enc_acts[ne]);
        for (l, layer) in self.enc.iter().enumerate().rev() {
            let g = &layer.geom;
            let (k_rows, cols_n) = (g.rows(), ns * layer.out_pos);
            let (lower, upper) = b.enc_d.split_at_mut(l + 1);
            let (da, dx) = (&upper[0], &mut lower[l]);
            bias_grad(da, layer.c_out, cols_n, &mut grad[layer.b_off..]);
            let (w_off, wl) = (layer.w_off, layer.c_out * k_rows);
            matmul(
                layer.c_out,
                k_rows,
                cols_n,
                da,
                Op::N,
                &b.enc_cols[l],
                Op::T,
                &mut grad[w_off..w_off + wl],
                false,
            );
            if l == 0 {
                break;
            }
            let cols = &mut b.enc_dcols[l];
            reuse(cols, k_rows * cols_n);
            matmul(
                k_rows,
                cols_n,
                layer.c_out,
                &p[w_off..w_off + wl],
                Op::T,
                da,
                Op::N,
                cols,
                false,
            );
            zeroed(dx, layer.c_in * ns * layer.in_pos);
            col2im(g, ns, cols, dx);
            relu_mask(dx, &b.enc_acts[l]);
        }
    }
}

#[derive(Clone, Copy)]
enum Act {
    Relu,
    Sigmoid,
}

/// Adds the per-channel bias to `[C, len]` and applies the activation in place.
fn bias_act(out: &mut [f32], bias: &[f32], len: usize, act: Act) {
    for (row, &bv) in out.chunks_exact_mut(len).zip(bias) {
        match act {
            Act::Relu => row.iter_mut().for_each(|v| *v = (*v + bv).max(0.0)),
            Act::Sigmoid => row
                .iter_mut()
                .for_each(|v| *v = 1.0 / (1.0 + (-(*v + bv)).exp())),
        }
    }
}

/// `g[c] = Σ d[c, ·]` over `[C, len]`.
fn bias_grad(d: &[f32], c: usize, len: usize, g: &mut [f32]) {
    for (gc, row) in g[..c].iter_mut().zip(d.chunks_exact(len)) {
        *gc = row.iter().sum();
    }
}

/// Zeroes gradients where the ReLU output was 0.
fn relu_mask(d: &mut [f32], act: &[f32]) {
    for (g, &a) in d.iter_mut().zip(act) {
        if a <= 0.0 {
            *g = 0.0;
        }
    }
}

/// `[C, N, P]` → `[N, C·P]`.
fn cnhw_to_rows(src: &[f32], c: usize, n: usize, p: usize, dst: &mut [f32]) {
    for ci in 0..c {
        for s in 0..n {
            dst[(s * c + ci) * p..(s * c + ci + 1) * p]
                .copy_from_slice(&src[(ci * n + s) * p..(ci * n + s + 1) * p]);
        }
    }
}

/// `[N, C·P]` → `[C, N, P]`.
fn rows_to_cnhw(src: &[f32], c: usize, n: usize, p: usize, dst: &mut [f32]) {
    for ci in 0..c {
        for s in 0..n {
            dst[(ci * n + s) * p..(ci * n + s + 1) * p]
                .copy_from_slice(&src[(s * c + ci) * p..(s * c + ci + 1) * p]);
        }
    }
}

/// `y[n, d_out] = x[n, d_in] · W + b`.
fn dense_fwd(l: &Dense, p: &[f32], x: &[f32], n: usize, y: &mut Vec<f32>) {
    reuse(y, n * l.d_out);
    let w = &p[l.w_off..l.w_off + l.d_in * l.d_out];
    matmul(n, l.d_out, l.d_in, x, Op::N, w, Op::N, y, false);
    let b = &p[l.b_off..l.b_off + l.d_out];
    for row in y.chunks_exact_mut(l.d_out) {
        for (v, &bv) in row.iter_mut().zip(b) {
            *v += bv;
        }
    }
}

/// Gradients of [`dense_fwd`]: dW = xᵀ·dy, db = Σ dy into `grad`; dx (=|+=) dy·Wᵀ.
#[allow(clippy::too_many_arguments)]
fn dense_bwd(
    l: &Dense,
    p: &[f32],
    x: &[f32],
    dy: &[f32],
    n: usize,
    grad: &mut [f32],
    dx: &mut [f32],
    accumulate_dx: bool,
) {
    let wl = l.d_in * l.d_out;
    matmul(
        l.d_in,
        l.d_out,
        n,
        x,
        Op::T,
        dy,
        Op::N,
        &mut grad[l.w_off..l.w_off + wl],
        false,
    );
    let gb = &mut grad[l.b_off..l.b_off + l.d_out];
    gb.fill(0.0);
    for row in dy.chunks_exact(l.d_out) {
        for (g, &v) in gb.iter_mut().zip(row) {
            *g += v;
        }
    }
    let w = &p[l.w_off..l.w_off + wl];
    matmul(n, l.d_in, l.d_out, dy, Op::N, w, Op::T, dx, accumulate_dx);
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::testutil::rand_vec;

    fn tiny(floor: f32) -> VaeNet {
        let l = |out_channels, kernel, stride, padding| ConvLayer {
            out_channels,
            kernel,
            stride,
            padding,
        };
        VaeNet::new(VaeSpec {
            input_size_px: 8,
            z_dim: 2,
            encoder: vec![l(3, 3, 2, 1), l(4, 2, 1, 0)],
            decoder_input_chw: [2, 3, 3],
            decoder: vec![l(4, 3, 1, 1), l(3, 4, 2, 0)],
            kl_floor_nats: floor,
            pixel_weight: Vec::new(),
            detail: None,
        })
        .expect("tiny spec is valid")
    }

    /// The definition, in f64, NCHW, one image at a time, straight from burn's layouts.
    fn reference_loss(net: &VaeNet, p: &[f64], x: &[f64], eps: &[f64]) -> f64 {
        let slot = |name: &str| {
            net.slots()
                .iter()
                .find(|s| s.name == name)
                .map(|s| s.offset)
                .expect("slot")
        };
        let spec = net.spec();
        let side0 = spec.input_size_px;
        let d = spec.z_dim;
        let n = x.len() / (3 * side0 * side0);
        let mut total = 0.0;
        for s in 0..n {
            let mut a: Vec<f64> = x[s * 3 * side0 * side0..(s + 1) * 3 * side0 * side0].to_vec();
            let (mut c, mut side) = (3usize, side0);
            for (i, l) in spec.encoder.iter().enumerate() {
                let (w, b) = (
                    slot(&format!("encoder.{i}.weight")),
                    slot(&format!("encoder.{i}.bias")),
                );
                let (k, st, pd) = (l.kernel, l.stride, l.padding);
                let so = (side + 2 * pd - k) / st + 1;
                let co_n = l.out_channels;
                let mut out = vec![0f64; co_n * so * so];
                for co in 0..co_n {
                    for oy in 0..so {
                        for ox in 0..so {
                            let mut v = p[b + co];
                            for ci in 0..c {
                                for ki in 0..k {
                                    for kj in 0..k {
                                        let iy = (oy * st + ki) as isize - pd as isize;
                                        let ix = (ox * st + kj) as isize - pd as isize;
                                        if iy < 0
                                            || ix < 0
                                            || iy as usize >= side
                                            || ix as usize >= side
                                        {
                                            continue;
                                        }
                                        v += p[w + ((co * c + ci) * k + ki) * k + kj]
                                            * a[(ci * side + iy as usize) * side + ix as usize];
                                    }
                                }
                            }
                            out[(co * so + oy) * so + ox] = v.max(0.0);
                        }
                    }
                }
                a = out;
                c = co_n;
                side = so;
            }
            let f = a.len();
            let lin = |name: &str, inp: &[f64], d_out: usize| -> Vec<f64> {
                let (w, b) = (
                    slot(&format!("{name}.weight")),
                    slot(&format!("{name}.bias")),
                );
                (0..d_out)
                    .map(|j| {
                        p[b + j]
                            + (0..inp.len())
                                .map(|i| inp[i] * p[w + i * d_out + j])
                                .sum::<f64>()
                    })
                    .collect()
            };
            let mu = lin("fc_mu", &a, d);
            let lv = lin("fc_log_var", &a[..f], d);
            let z: Vec<f64> = (0..d)
                .map(|j| mu[j] + (0.5 * lv[j]).exp() * eps[s * d + j])
                .collect();
            let kl: f64 = -0.5
                * (0..d)
                    .map(|j| 1.0 + lv[j] - mu[j] * mu[j] - lv[j].exp())
                    .sum::<f64>();
            let [dc, dh, _] = spec.decoder_input_chw;
            let mut a = lin("dec_fc", &z, dc * dh * dh);
            let (mut c, mut side) = (dc, dh);
            let nl = spec.decoder.len();
            for (i, l) in spec.decoder.iter().enumerate() {
                let (w, b) = (
                    slot(&format!("decoder.{i}.weight")),
                    slot(&format!("decoder.{i}.bias")),
                );
                let (k, st, pd) = (l.kernel, l.stride, l.padding);
                let so = (side - 1) * st + k - 2 * pd;
                let co_n = l.out_channels;
                let mut out = vec![0f64; co_n * so * so];
                for ci in 0..c {
                    for iy in 0..side {
                        for ix in 0..side {
                            for co in 0..co_n {
                                for ki in 0..k {
                                    for kj in 0..k {
                                        let oy = (iy * st + ki) as isize - pd as isize;
                                        let ox = (ix * st + kj) as isize - pd as isize;
                                        if oy < 0
                                            || ox < 0
                                            || oy as usize >= so
                                            || ox as usize >= so
                                        {
                                            continue;
                                        }
                                        out[(co * so + oy as usize) * so + ox as usize] += a
                                            [(ci * side + iy) * side + ix]
                                            * p[w + ((ci * co_n + co) * k + ki) * k + kj];
                                    }
                                }
                            }
                        }
                    }
                }
                for co in 0..co_n {
                    for v in &mut out[co * so * so..(co + 1) * so * so] {
                        *v += p[b + co];
                        *v = if i + 1 == nl {
                            1.0 / (1.0 + (-*v).exp())
                        } else {
                            v.max(0.0)
                        };
                    }
                }
                a = out;
                c = co_n;
                side = so;
            }
            let xs = &x[s * 3 * side0 * side0..(s + 1) * 3 * side0 * side0];
            let hw = side0 * side0;
            let wt = |i: usize| spec.pixel_weight.get(i % hw).map_or(1.0, |&w| f64::from(w));
            let sse: f64 = a
                .iter()
                .zip(xs)
                .enumerate()
                .map(|(i, (y, x))| wt(i) * (y.clamp(1e-8, 1.0 - 1e-8) - x).powi(2))
                .sum();
            // The detail term straight from its definition: e − mean of e over the k×k window
            // (zero outside, divided by k²), squared, per channel.
            let detail: f64 = spec.detail.map_or(0.0, |d| {
                let r = (d.kernel / 2) as i64;
                let e = |c: usize, py: i64, px: i64| {
                    if py < 0 || px < 0 || py >= side0 as i64 || px >= side0 as i64 {
                        return 0.0;
                    }
                    let i = (c * side0 + py as usize) * side0 + px as usize;
                    a[i].clamp(1e-8, 1.0 - 1e-8) - xs[i]
                };
                let mut sum = 0.0;
                for c in 0..3 {
                    for py in 0..side0 as i64 {
                        for px in 0..side0 as i64 {
                            let mut blur = 0.0;
                            for dy in -r..=r {
                                for dx in -r..=r {
                                    blur += e(c, py + dy, px + dx);
                                }
                            }
                            let h = e(c, py, px) - blur / (d.kernel * d.kernel) as f64;
                            sum += h * h;
                        }
                    }
                }
                f64::from(d.weight) * sum
            });
            total += sse + detail + kl.max(spec.kl_floor_nats as f64);
        }
        total / n as f64
    }

    fn check_gradient(floor: f32) {
        check_gradient_of(tiny(floor), floor);
    }

    fn check_gradient_of(net: VaeNet, floor: f32) {
        let n = 3;
        let params = rand_vec(net.param_count(), 0.4, 11);
        let x: Vec<f32> = rand_vec(n * 3 * 64, 0.5, 12)
            .iter()
            .map(|v| v + 0.5)
            .collect();
        let eps = rand_vec(n * 2, 1.0, 13);
        let mut grad = vec![0f32; net.param_count()];
        let mut scratch = VaeScratch::default();
        let got = net
            .loss_and_grad(&params, &x, &eps, &mut grad, &mut scratch)
            .expect("shapes fit");
        let p64: Vec<f64> = params.iter().map(|&v| v as f64).collect();
        let x64: Vec<f64> = x.iter().map(|&v| v as f64).collect();
        let e64: Vec<f64> = eps.iter().map(|&v| v as f64).collect();
        let want = reference_loss(&net, &p64, &x64, &e64);
        assert!(
            (got.total as f64 - want).abs() < 1e-4 * want.abs().max(1.0),
            "loss {} vs reference {want}",
            got.total
        );
        let h = 1e-6;
        let mut worst = (0.0f64, 0usize);
        for i in 0..params.len() {
            let mut pp = p64.clone();
            pp[i] += h;
            let up = reference_loss(&net, &pp, &x64, &e64);
            pp[i] -= 2.0 * h;
            let down = reference_loss(&net, &pp, &x64, &e64);
            let fd = (up - down) / (2.0 * h);
            let err = (grad[i] as f64 - fd).abs() / fd.abs().max(1e-2);
            if err > worst.0 {
                worst = (err, i);
            }
        }
        let slot = net
            .slots()
            .iter()
            .find(|s| s.range().contains(&worst.1))
            .map(|s| s.name.clone());
        assert!(
            worst.0 < 2e-3,
            "floor {floor}: worst relative gradient error {:.2e} at {} ({slot:?})",
            worst.0,
            worst.1
        );
    }

    #[test]
    fn gradient_matches_finite_differences_of_the_definition_with_the_kl_active() {
        check_gradient(0.0);
    }

    #[test]
    fn gradient_matches_finite_differences_below_the_kl_floor() {
        check_gradient(1e3);
    }

    #[test]
    fn gradient_matches_finite_differences_with_pixel_weights() {
        let spec = tiny(0.0).spec().clone();
        let hw = spec.input_size_px * spec.input_size_px;
        let pixel_weight = (0..hw).map(|i| 0.5 + (i % 7) as f32).collect();
        let net = VaeNet::new(VaeSpec {
            pixel_weight,
            ..spec
        })
        .expect("weights fit");
        check_gradient_of(net, 0.0);
    }

    #[test]
    fn gradient_matches_finite_differences_with_the_detail_loss() {
        let spec = tiny(0.0).spec().clone();
        let net = VaeNet::new(VaeSpec {
            detail: Some(DetailLoss {
                kernel: 3,
                weight: 4.0,
            }),
            ..spec
        })
        .expect("a 3 px window fits 8 px frames");
        check_gradient_of(net, 0.0);
    }

    #[test]
    fn high_pass_removes_the_window_mean() {
        // A constant plane keeps only its border (the window reaches past the frame), a single
        // spike loses 1/k² of itself and spreads −1/k² over its window.
        let side = 5;
        let mut tmp = Vec::new();
        let mut out = vec![0f32; side * side];
        high_pass(&[1.0; 25], side, 3, &mut tmp, &mut out);
        assert!(out[2 * side + 2].abs() < 1e-6, "{out:?}");
        assert!((out[0] - (1.0 - 4.0 / 9.0)).abs() < 1e-6, "{out:?}");
        let mut spike = vec![0f32; 25];
        spike[12] = 9.0;
        high_pass(&spike, side, 3, &mut tmp, &mut out);
        assert!(
            (out[12] - 8.0).abs() < 1e-5 && (out[6] + 1.0).abs() < 1e-5,
            "{out:?}"
        );
        assert!(out[0].abs() < 1e-6, "{out:?}");
    }

    #[test]
    fn a_detail_window_that_is_even_or_too_large_is_refused() {
        for kernel in [4, 9] {
            let spec = tiny(0.0).spec().clone();
            let e = VaeNet::new(VaeSpec {
                detail: Some(DetailLoss {
                    kernel,
                    weight: 1.0,
                }),
                ..spec
            })
            .expect_err("refused");
            assert!(e.to_string().contains("detail loss"), "{e}");
        }
    }

    #[test]
    fn pixel_weights_of_the_wrong_length_are_refused() {
        let spec = tiny(0.0).spec().clone();
        let e = VaeNet::new(VaeSpec {
            pixel_weight: vec![1.0; 3],
            ..spec
        })
        .expect_err("3 weights for 64 pixels");
        assert!(e.to_string().contains("3 values for 64 pixels"), "{e}");
    }

    #[test]
    fn splitting_the_batch_across_threads_gives_the_same_gradient() {
        let net = tiny(0.5);
        let n = 5;
        let params = rand_vec(net.param_count(), 0.4, 21);
        let x: Vec<f32> = rand_vec(n * 3 * 64, 0.5, 22)
            .iter()
            .map(|v| v + 0.5)
            .collect();
        let eps = rand_vec(n * 2, 1.0, 23);
        let run = |threads: usize| {
            let pool = rayon::ThreadPoolBuilder::new()
                .num_threads(threads)
                .build()
                .expect("pool");
            pool.install(|| {
                let mut g = vec![0f32; net.param_count()];
                let l = net
                    .loss_and_grad(&params, &x, &eps, &mut g, &mut VaeScratch::default())
                    .expect("fits");
                (l, g)
            })
        };
        let (l1, g1) = run(1);
        let (l2, g2) = run(2);
        assert!((l1.total - l2.total).abs() < 1e-4);
        crate::testutil::assert_close("grad", &g1, &g2, 1e-5);
    }

    #[test]
    fn wrong_sizes_are_errors_not_panics() {
        let net = tiny(0.0);
        let p = vec![0f32; net.param_count()];
        let mut s = VaeScratch::default();
        let e = net
            .loss(&p, &[0.0; 100], &[0.0; 2], &mut s)
            .expect_err("bad frames");
        assert!(e.to_string().contains("frames"), "{e}");
        let e = net
            .loss(&p, &[0.0; 192], &[0.0; 3], &mut s)
            .expect_err("bad eps");
        assert!(e.to_string().contains("eps"), "{e}");
        let e = net
            .loss(&p[1..], &[0.0; 192], &[0.0; 2], &mut s)
            .expect_err("bad params");
        assert!(e.to_string().contains("params"), "{e}");
        let bad = VaeSpec {
            decoder: vec![],
            ..net.spec().clone()
        };
        assert!(VaeNet::new(bad).is_err());
    }
}
