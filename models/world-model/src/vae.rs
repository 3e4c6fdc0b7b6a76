//! The VAE (f_enc: frame → μ, log σ²; f_dec: z → frame) and its loss with the free-bits floor.
//!
//! Layers follow the original PyTorch code: no padding unless the config says so, ReLU after
//! every conv and transposed conv except the last, which is a sigmoid clamped to
//! [1e-8, 1 − 1e-8]; the decoder's linear layer has no activation. Input tensors are NCHW in
//! [0, 1]. Turning rgb8 bytes into tensors lives in `data.rs`; training loops in `train.rs`.

use burn::nn::conv::{Conv2d, Conv2dConfig, ConvTranspose2d, ConvTranspose2dConfig};
use burn::nn::{Linear, LinearConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::activation::{relu, sigmoid};
use burn::tensor::module::avg_pool2d;
use burn::tensor::ops::AvgPoolOptions;

use dropj_kernels::vae::DetailLoss;

use crate::config::VaeConfig;

/// The VAE module.
#[derive(Module, Debug)]
pub struct Vae {
    /// Encoder convolutions.
    pub encoder: Vec<Conv2d>,
    /// μ head.
    pub fc_mu: Linear,
    /// log σ² head.
    pub fc_log_var: Linear,
    /// Decoder input layer.
    pub dec_fc: Linear,
    /// Decoder transposed convolutions.
    pub decoder: Vec<ConvTranspose2d>,
    /// Decoder input shape (C, H, W).
    #[module(skip)]
    pub dec_chw: [usize; 3],
    /// Free-bits floor on the per-sample KL, in nats (kl_tolerance · d).
    #[module(skip)]
    pub kl_floor_nats: f32,
    /// Frame side in pixels (input and output).
    #[module(skip)]
    pub size_px: usize,
    /// Weight of each pixel's squared error, row-major (empty: all 1, the original loss).
    #[module(skip)]
    pub pixel_weight: Vec<f32>,
    /// The detail term of the loss, as the kernels take it (none: the original loss).
    #[module(skip)]
    pub detail: Option<DetailLoss>,
}

/// Outputs of a training forward pass.
pub struct VaeOutput {
    /// Reconstruction, NCHW in (0, 1).
    pub recon: Tensor<4>,
    /// Posterior means [N, d].
    pub mu: Tensor<2>,
    /// Posterior log-variances [N, d].
    pub log_var: Tensor<2>,
}

/// Loss terms (each averaged over the batch).
pub struct VaeLoss {
    /// Total = reconstruction + floored KL (the tensor to differentiate).
    pub total: Tensor<1>,
    /// Per-image summed squared error, batch mean.
    pub recon_sse: Tensor<1>,
    /// KL before the floor, batch mean.
    pub kl: Tensor<1>,
}

impl Vae {
    /// Builds a freshly initialised VAE; `cfg` must be valid (see [`VaeConfig::validate`]).
    pub fn new(cfg: &VaeConfig, device: &Device) -> Result<Vae, String> {
        cfg.validate()?;
        let mut in_ch = 3;
        let encoder = cfg
            .encoder
            .iter()
            .map(|c| {
                let layer = Conv2dConfig::new([in_ch, c.out_channels], [c.kernel, c.kernel])
                    .with_stride([c.stride, c.stride])
                    .with_padding(PaddingConfig2d::Explicit(
                        c.padding, c.padding, c.padding, c.padding,
                    ))
                    .init(device);
                in_ch = c.out_channels;
                layer
            })
            .collect();
        let flat = cfg.flat_len()?;
        let [dc, dh, dw] = cfg.decoder_input_chw;
        let mut in_ch = dc;
        let decoder = cfg
            .decoder
            .iter()
            .map(|c| {
                let layer =
                    ConvTranspose2dConfig::new([in_ch, c.out_channels], [c.kernel, c.kernel])
                        .with_stride([c.stride, c.stride])
                        .with_padding([c.padding, c.padding])
                        .init(device);
                in_ch = c.out_channels;
                layer
            })
            .collect();
        Ok(Vae {
            encoder,
            fc_mu: LinearConfig::new(flat, cfg.z_dim).init(device),
            fc_log_var: LinearConfig::new(flat, cfg.z_dim).init(device),
            dec_fc: LinearConfig::new(cfg.z_dim, dc * dh * dw).init(device),
            decoder,
            dec_chw: cfg.decoder_input_chw,
            kl_floor_nats: cfg.kl_tolerance * cfg.z_dim as f32,
            size_px: cfg.input_size_px,
            pixel_weight: cfg
                .focus
                .map(|f| f.pixel_weights(cfg.input_size_px))
                .unwrap_or_default(),
            detail: cfg.detail.filter(|d| d.weight > 0.0).map(|d| DetailLoss {
                kernel: d.kernel,
                weight: d.weight,
            }),
        })
    }

    /// f_enc: frames [N, 3, H, W] in [0, 1] → (μ, log σ²), each [N, d].
    pub fn encode(&self, x: Tensor<4>) -> (Tensor<2>, Tensor<2>) {
        let mut h = x;
        for conv in &self.encoder {
            h = relu(conv.forward(h));
        }
        let h: Tensor<2> = h.flatten(1, 3);
        (self.fc_mu.forward(h.clone()), self.fc_log_var.forward(h))
    }

    /// f_dec: latents [N, d] → frames [N, 3, H, W] in (0, 1).
    pub fn decode(&self, z: Tensor<2>) -> Tensor<4> {
        let n = z.dims()[0];
        let [c, h, w] = self.dec_chw;
        let mut x: Tensor<4> = self.dec_fc.forward(z).reshape([n, c, h, w]);
        let last = self.decoder.len().saturating_sub(1);
        for (i, deconv) in self.decoder.iter().enumerate() {
            x = deconv.forward(x);
            x = if i == last {
                sigmoid(x).clamp(1e-8, 1.0 - 1e-8)
            } else {
                relu(x)
            };
        }
        x
    }

    /// Training forward pass with the reparameterised sample z = μ + σ·ε.
    pub fn forward(&self, x: Tensor<4>) -> VaeOutput {
        let (mu, log_var) = self.encode(x);
        let eps = Tensor::random(mu.shape(), Distribution::Normal(0.0, 1.0), &mu.device());
        self.forward_from(mu, log_var, eps)
    }

    /// [`Vae::forward`] with given standard-normal draws `eps` [N, d] (reproducible passes;
    /// the kernels' gradients are tested against this).
    pub fn forward_with_eps(&self, x: Tensor<4>, eps: Tensor<2>) -> VaeOutput {
        let (mu, log_var) = self.encode(x);
        self.forward_from(mu, log_var, eps)
    }

    fn forward_from(&self, mu: Tensor<2>, log_var: Tensor<2>, eps: Tensor<2>) -> VaeOutput {
        let z = mu.clone() + (log_var.clone() * 0.5).exp() * eps;
        VaeOutput {
            recon: self.decode(z),
            mu,
            log_var,
        }
    }

    /// The training loss: per-image summed squared error (batch mean; each pixel's weighed by
    /// the focus when the config has one, else the original's) plus the batch mean of
    /// `max(KL_i, kl_floor)` (per-sample free bits).
    pub fn loss(&self, out: &VaeOutput, x: Tensor<4>) -> VaeLoss {
        let diff = out.recon.clone() - x;
        let sq = diff.clone().square();
        let sq = if self.pixel_weight.is_empty() {
            sq
        } else {
            let s = self.size_px;
            let w: Tensor<4> = Tensor::from_data(
                TensorData::new(self.pixel_weight.clone(), [1, 1, s, s]),
                &sq.device(),
            );
            sq * w
        };
        let mut loss = loss_of_squares(sq, out, self.kl_floor_nats);
        if let Some(DetailLoss { kernel: k, weight }) = self.detail {
            // e − box_k(e): zero padding, always divided by k² (the kernels' operator).
            let blur = avg_pool2d(
                diff.clone(),
                AvgPoolOptions::new([k, k])
                    .with_stride([1, 1])
                    .with_padding([k / 2, k / 2]),
            );
            let hp = (diff - blur).square();
            let term: Tensor<1> = hp.flatten::<2>(1, 3).sum_dim(1).mean() * weight;
            loss.total = loss.total + term.clone();
            loss.recon_sse = loss.recon_sse + term;
        }
        loss
    }
}

/// [`Vae::loss`] of the original (every pixel alike) as a free function of the floor in nats.
pub fn vae_loss(out: &VaeOutput, x: Tensor<4>, kl_floor_nats: f32) -> VaeLoss {
    let diff = out.recon.clone() - x;
    loss_of_squares(diff.square(), out, kl_floor_nats)
}

fn loss_of_squares(sq: Tensor<4>, out: &VaeOutput, kl_floor_nats: f32) -> VaeLoss {
    let sse: Tensor<1> = sq.flatten::<2>(1, 3).sum_dim(1).mean();
    let mu = out.mu.clone();
    let lv = out.log_var.clone();
    // KL(q || N(0, I)) per sample = −½ Σ (1 + log σ² − μ² − σ²)
    let kl_i: Tensor<2> = ((lv.clone() + 1.0) - mu.square() - lv.exp()).sum_dim(1) * (-0.5);
    let kl_floored = kl_i.clone().clamp_min(kl_floor_nats).mean();
    VaeLoss {
        total: sse.clone() + kl_floored,
        recon_sse: sse,
        kl: kl_i.mean(),
    }
}
