//! Architecture and training configurations of the world model, as plain serde data.
//!
//! The presets are the paper's Car Racing network (`cr`, 84×84, channels 24-48-96-192-384,
//! d = 32, LSTM 256, 5 mixtures), the paper's Obstacle Car Racing network (`ocr`, 128×128,
//! 64-…-1024, d = 64, LSTM 1024, 7 mixtures), a small `quick` default that trains on two CPU
//! cores in minutes, and the World-Models 64×64 VAE (`vae64`) used only by the benchmark.
//! Building modules from a config lives in `vae.rs` / `mdn.rs`; this file holds no tensors.

use serde::{Deserialize, Serialize};

/// One convolution (encoder) or transposed convolution (decoder) layer.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub struct ConvSpec {
    /// Output channels.
    pub out_channels: usize,
    /// Square kernel size in pixels.
    pub kernel: usize,
    /// Stride in pixels.
    pub stride: usize,
    /// Zero padding in pixels on each side.
    pub padding: usize,
}

const fn conv(out_channels: usize, kernel: usize, stride: usize, padding: usize) -> ConvSpec {
    ConvSpec {
        out_channels,
        kernel,
        stride,
        padding,
    }
}

/// The VAE: encoder convs (ReLU), two linear heads (μ, log σ²), a linear decoder input
/// reshaped to `decoder_input_chw`, decoder transposed convs (ReLU, last one sigmoid).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VaeConfig {
    /// Input frames are `input_size_px` × `input_size_px` RGB.
    pub input_size_px: usize,
    /// Latent dimension d.
    pub z_dim: usize,
    /// Encoder layers, 3 input channels.
    pub encoder: Vec<ConvSpec>,
    /// Shape the decoder's linear output is reshaped to: channels, height, width.
    pub decoder_input_chw: [usize; 3],
    /// Decoder layers; the last must output 3 channels of `input_size_px`².
    pub decoder: Vec<ConvSpec>,
    /// Free-bits floor per latent dimension: the KL term is `max(KL_i, kl_tolerance · d)`.
    pub kl_tolerance: f32,
    /// Beyond the paper: a region of the frame whose squared error weighs more (none: the
    /// original loss, every pixel alike).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focus: Option<Focus>,
    /// Beyond the paper: an extra loss on the fine detail of the reconstruction error (none:
    /// the original loss).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub detail: Option<Detail>,
}

/// `weight · Σ (e − box_k(e))²` added to the VAE's loss, e the reconstruction error and
/// `box_k` its mean over a k×k window: squared error on what a k-pixel blur removes. The grass's
/// checker squares differ from the grass by 0.1 in one channel; under the plain squared error
/// the quick VAE paints them over, and with them the ground's motion, the only sign of the car's
/// speed on a straight (a labeller reads progress from it). This term weighs their edges (and
/// the road's and kerbs') on their own.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Detail {
    /// Odd window side k in pixels, below the frame's side.
    pub kernel: usize,
    /// Weight of the term (0: off).
    pub weight: f32,
}

impl Detail {
    /// Checks the window and the weight.
    pub fn validate(&self, side: usize) -> Result<(), String> {
        if self.kernel.is_multiple_of(2) || self.kernel >= side {
            return Err(format!(
                "vae.detail.kernel {} must be odd and below the frame's {side} px",
                self.kernel
            ));
        }
        if !(self.weight.is_finite() && self.weight >= 0.0) {
            return Err(format!(
                "vae.detail.weight {} is not a number ≥ 0",
                self.weight
            ));
        }
        Ok(())
    }
}

/// A rectangle of the frame, as fractions of its width and height, whose pixels' squared
/// errors are multiplied by `weight` in the VAE's reconstruction loss. Where a labeller reads
/// safety (the few pixels beside the car's wheels), the original loss spends as much on a
/// pixel as anywhere else in the frame, and the quick VAE draws the road's edge there about
/// a wheel's width off; weighing that region makes the model's frames readable where it matters.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Focus {
    /// Left edge, fraction of the width.
    pub x0: f32,
    /// Right edge (exclusive), fraction of the width.
    pub x1: f32,
    /// Top edge, fraction of the height.
    pub y0: f32,
    /// Bottom edge (exclusive), fraction of the height.
    pub y1: f32,
    /// Weight of a pixel inside (outside: 1).
    pub weight: f32,
}

impl Focus {
    /// The per-pixel weights of a `side`² frame, row-major.
    pub fn pixel_weights(&self, side: usize) -> Vec<f32> {
        let s = side as f32;
        let inside = |v: usize, lo: f32, hi: f32| {
            let c = v as f32 + 0.5;
            c >= lo * s && c < hi * s
        };
        (0..side * side)
            .map(|i| {
                if inside(i % side, self.x0, self.x1) && inside(i / side, self.y0, self.y1) {
                    self.weight
                } else {
                    1.0
                }
            })
            .collect()
    }

    /// Checks the rectangle and the weight.
    pub fn validate(&self) -> Result<(), String> {
        let frac = |v: f32| (0.0..=1.0).contains(&v);
        if !(frac(self.x0) && frac(self.x1) && frac(self.y0) && frac(self.y1))
            || self.x0 >= self.x1
            || self.y0 >= self.y1
        {
            return Err(format!(
                "vae.focus: the rectangle x {}..{}, y {}..{} is not inside 0..1 with x0 < x1, y0 < y1",
                self.x0, self.x1, self.y0, self.y1
            ));
        }
        if !(self.weight.is_finite() && self.weight > 0.0) {
            return Err(format!(
                "vae.focus.weight {} is not a positive number",
                self.weight
            ));
        }
        Ok(())
    }
}

/// The MDN-RNN: one LSTM over `[z, a]` and a factorised Gaussian-mixture head over the next z.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct MdnConfig {
    /// Latent dimension (must equal the VAE's).
    pub z_dim: usize,
    /// Action dimension (steer, gas, brake).
    pub action_dim: usize,
    /// LSTM units m.
    pub hidden: usize,
    /// Gaussians per latent dimension.
    pub mixtures: usize,
    /// Residual mixture means: the head predicts Δ and the means are `z_t + Δ_k` (so an
    /// untrained model starts at "copy the last latent", and at 50 Hz, where consecutive
    /// latents differ little, it only has to learn the change). Off = the reference's head,
    /// which predicts the means directly (every preset keeps it). Fed its own predictions, a
    /// residual head integrates its errors with nothing pulling z back: on the driver-mix data
    /// its closed-loop dreams left the VAE's manifold after about 70-95 steps, the direct head's
    /// stayed on it for 1000 steps with a lower next-latent error (see the README).
    #[serde(default)]
    pub residual: bool,
}

/// Both parts of the world model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ArchConfig {
    /// Preset name this came from (informational; mismatch checks use the fields).
    pub name: String,
    /// The VAE.
    pub vae: VaeConfig,
    /// The MDN-RNN.
    pub mdn: MdnConfig,
}

/// Output spatial size of a convolution.
pub fn conv_out(size: usize, c: &ConvSpec) -> Option<usize> {
    if c.stride == 0 || c.kernel == 0 {
        return None;
    }
    (size + 2 * c.padding)
        .checked_sub(c.kernel)
        .map(|v| v / c.stride + 1)
}

/// Output spatial size of a transposed convolution.
pub fn deconv_out(size: usize, c: &ConvSpec) -> Option<usize> {
    if size == 0 || c.stride == 0 || c.kernel == 0 {
        return None;
    }
    ((size - 1) * c.stride + c.kernel).checked_sub(2 * c.padding)
}

impl VaeConfig {
    /// Channels × height × width after the encoder convs, or an error naming the broken layer.
    pub fn encoder_output_chw(&self) -> Result<[usize; 3], String> {
        let mut s = self.input_size_px;
        let mut ch = 3;
        for (i, c) in self.encoder.iter().enumerate() {
            s = conv_out(s, c)
                .filter(|&v| v > 0)
                .ok_or_else(|| format!("encoder layer {i} has no output for input {s} px"))?;
            ch = c.out_channels;
        }
        Ok([ch, s, s])
    }

    /// Checks that the decoder maps `decoder_input_chw` to 3 × input² and the encoder is valid.
    pub fn validate(&self) -> Result<(), String> {
        self.encoder_output_chw()?;
        if let Some(f) = &self.focus {
            f.validate()?;
        }
        if let Some(d) = &self.detail {
            d.validate(self.input_size_px)?;
        }
        if self.decoder_input_chw[1] != self.decoder_input_chw[2] {
            return Err("decoder input must be square".into());
        }
        let mut s = self.decoder_input_chw[1];
        let mut ch = self.decoder_input_chw[0];
        for (i, c) in self.decoder.iter().enumerate() {
            s = deconv_out(s, c)
                .filter(|&v| v > 0)
                .ok_or_else(|| format!("decoder layer {i} has no output"))?;
            ch = c.out_channels;
        }
        if ch != 3 || s != self.input_size_px {
            return Err(format!(
                "decoder outputs {ch}×{s}×{s}, expected 3×{0}×{0}",
                self.input_size_px
            ));
        }
        Ok(())
    }

    /// Flattened encoder output length (input of the μ / log σ² heads).
    pub fn flat_len(&self) -> Result<usize, String> {
        let [c, h, w] = self.encoder_output_chw()?;
        Ok(c * h * w)
    }
}

impl ArchConfig {
    /// A preset by name: `quick`, `sharp`, `cr`, `ocr`, `vae64`.
    pub fn preset(name: &str) -> Option<ArchConfig> {
        match name {
            "quick" => Some(Self::quick()),
            "sharp" => Some(Self::sharp()),
            "cr" => Some(Self::cr()),
            "ocr" => Some(Self::ocr()),
            "vae64" => Some(Self::vae64()),
            _ => None,
        }
    }

    /// Names accepted by [`ArchConfig::preset`].
    pub const PRESETS: [&'static str; 5] = ["quick", "sharp", "cr", "ocr", "vae64"];

    fn cr_like(name: &str, ch1: usize, hidden: usize) -> ArchConfig {
        ArchConfig {
            name: name.into(),
            vae: VaeConfig {
                input_size_px: 84,
                z_dim: 32,
                encoder: vec![
                    conv(ch1, 4, 2, 0),
                    conv(2 * ch1, 4, 2, 0),
                    conv(4 * ch1, 4, 2, 0),
                    conv(8 * ch1, 4, 1, 0),
                    conv(16 * ch1, 4, 1, 0),
                ],
                decoder_input_chw: [16 * ch1, 2, 2],
                decoder: vec![
                    conv(8 * ch1, 4, 1, 0),
                    conv(4 * ch1, 4, 1, 0),
                    conv(2 * ch1, 5, 2, 0),
                    conv(ch1, 5, 2, 0),
                    conv(3, 4, 2, 0),
                ],
                kl_tolerance: 0.5,
                focus: None,
                detail: None,
            },
            mdn: MdnConfig {
                z_dim: 32,
                action_dim: 3,
                hidden,
                mixtures: 5,
                residual: false,
            },
        }
    }

    /// The paper's Car Racing world model (VAE 3.34 M parameters, LSTM 256, 5 mixtures).
    pub fn cr() -> ArchConfig {
        Self::cr_like("cr", 24, 256)
    }

    /// The CPU default: the CR topology at a third of the channels (8-16-32-64-128), LSTM 128,
    /// the reference's direct mixture means (not residual: see [`MdnConfig::residual`]).
    pub fn quick() -> ArchConfig {
        Self::cr_like("quick", 8, 128)
    }

    /// Beyond the paper: frames a labeller can read. The CR topology at two thirds of the
    /// channels (16-32-64-128-256), d = 64, LSTM 128, and a focus ×8 on the car's neighbourhood
    /// (columns 30-53, rows 58-83 of the 84×84 frame: where the wheels meet the road's edge).
    /// The quick VAE draws a car that is half on the kerb as on the road; this one draws the
    /// edge where it is (the labeller's README has the measurement). About twice the quick VAE's
    /// cost per step.
    pub fn sharp() -> ArchConfig {
        let mut a = Self::cr_like("sharp", 16, 128);
        a.vae.z_dim = 64;
        a.mdn.z_dim = 64;
        a.vae.focus = Some(Focus {
            x0: 30.0 / 84.0,
            x1: 54.0 / 84.0,
            y0: 58.0 / 84.0,
            y1: 1.0,
            weight: 8.0,
        });
        a
    }

    /// The paper's Obstacle Car Racing world model (128×128, d = 64, LSTM 1024, 7 mixtures).
    pub fn ocr() -> ArchConfig {
        ArchConfig {
            name: "ocr".into(),
            vae: VaeConfig {
                input_size_px: 128,
                z_dim: 64,
                encoder: vec![
                    conv(64, 4, 2, 1),
                    conv(128, 4, 2, 1),
                    conv(256, 4, 2, 1),
                    conv(512, 4, 2, 1),
                    conv(1024, 4, 2, 1),
                ],
                decoder_input_chw: [1024, 4, 4],
                decoder: vec![
                    conv(512, 4, 2, 1),
                    conv(256, 4, 2, 1),
                    conv(128, 4, 2, 1),
                    conv(64, 4, 2, 1),
                    conv(3, 4, 2, 1),
                ],
                kl_tolerance: 2.0,
                focus: None,
                detail: None,
            },
            mdn: MdnConfig {
                z_dim: 64,
                action_dim: 3,
                hidden: 1024,
                mixtures: 7,
                residual: false,
            },
        }
    }

    /// World-Models 64×64 VAE (32-64-128-256, stride 2), for the side-by-side benchmark.
    pub fn vae64() -> ArchConfig {
        ArchConfig {
            name: "vae64".into(),
            vae: VaeConfig {
                input_size_px: 64,
                z_dim: 32,
                encoder: vec![
                    conv(32, 4, 2, 0),
                    conv(64, 4, 2, 0),
                    conv(128, 4, 2, 0),
                    conv(256, 4, 2, 0),
                ],
                decoder_input_chw: [1024, 1, 1],
                decoder: vec![
                    conv(128, 5, 2, 0),
                    conv(64, 5, 2, 0),
                    conv(32, 6, 2, 0),
                    conv(3, 6, 2, 0),
                ],
                kl_tolerance: 0.5,
                focus: None,
                detail: None,
            },
            mdn: MdnConfig {
                z_dim: 32,
                action_dim: 3,
                hidden: 256,
                mixtures: 5,
                residual: false,
            },
        }
    }

    /// Checks internal consistency (VAE shapes, matching latent sizes).
    pub fn validate(&self) -> Result<(), String> {
        let v = &self.vae;
        if v.encoder.is_empty() || v.decoder.is_empty() {
            return Err("the VAE needs at least one encoder and one decoder layer".into());
        }
        if v.z_dim == 0 || v.input_size_px == 0 {
            return Err("z_dim and input_size_px must be at least 1".into());
        }
        if let Some((i, _)) = v
            .encoder
            .iter()
            .chain(&v.decoder)
            .enumerate()
            .find(|(_, c)| c.stride == 0 || c.kernel == 0 || c.out_channels == 0)
        {
            return Err(format!(
                "layer {i} (encoder layers first, then decoder): stride, kernel and channels must be at least 1"
            ));
        }
        if self.mdn.action_dim != 3 {
            return Err(format!(
                "mdn.action_dim is {}, but the car's actions are (steer, gas, brake): 3",
                self.mdn.action_dim
            ));
        }
        self.vae.validate()?;
        if self.vae.z_dim != self.mdn.z_dim {
            return Err(format!(
                "VAE z_dim {} differs from MDN-RNN z_dim {}",
                self.vae.z_dim, self.mdn.z_dim
            ));
        }
        if self.mdn.mixtures == 0 || self.mdn.hidden == 0 {
            return Err("MDN-RNN needs at least one mixture and one unit".into());
        }
        Ok(())
    }

    /// Every field where `self` (a checkpoint) and `other` (requested) differ, as
    /// `"field: checkpoint X, requested Y"` joined by `"; "`; `None` when the architectures
    /// are the same (the preset name alone does not count).
    pub fn mismatch(&self, other: &ArchConfig) -> Option<String> {
        let a = serde_json::to_value(self).ok()?;
        let b = serde_json::to_value(other).ok()?;
        let mut out = Vec::new();
        differences("", &a, &b, &mut out);
        (!out.is_empty()).then(|| out.join("; "))
    }
}

fn differences(path: &str, a: &serde_json::Value, b: &serde_json::Value, out: &mut Vec<String>) {
    use serde_json::Value;
    match (a, b) {
        (Value::Object(ma), Value::Object(mb)) => {
            for (k, va) in ma {
                if k == "name" && path.is_empty() {
                    continue;
                }
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                match mb.get(k) {
                    Some(vb) => differences(&p, va, vb, out),
                    None => out.push(format!("{p}: checkpoint {va}, requested (missing)")),
                }
            }
            // A field only the requested architecture has (a focus or a detail term added).
            for (k, vb) in mb.iter().filter(|(k, _)| !ma.contains_key(*k)) {
                let p = if path.is_empty() {
                    k.clone()
                } else {
                    format!("{path}.{k}")
                };
                out.push(format!("{p}: checkpoint (missing), requested {vb}"));
            }
        }
        (Value::Array(xa), Value::Array(xb)) if xa.len() == xb.len() => {
            for (i, (va, vb)) in xa.iter().zip(xb).enumerate() {
                differences(&format!("{path}[{i}]"), va, vb, out);
            }
        }
        _ if a == b => {}
        _ => out.push(format!("{path}: checkpoint {a}, requested {b}")),
    }
}

/// Which latents the MDN-RNN is trained on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum MdnLatents {
    /// Inputs and targets re-sampled from the posterior N(μ, σ²) for every batch (the
    /// original). The targets then carry the posterior noise, which at 50 Hz is far larger than
    /// the step-to-step change of μ that the model is meant to learn.
    Sampled,
    /// The posterior means μ as inputs and targets: what the LSTM is fed when it tracks the
    /// real env (reference §3.3) and what `eval` scores.
    Mean,
}

/// Training hyper-parameters (defaults are the CPU-friendly `quick` schedule).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default)]
pub struct TrainConfig {
    /// VAE mini-batch size (paper: 32).
    pub vae_batch: usize,
    /// VAE initial learning rate (paper: 1e-4, lowered on plateaus to 1e-5).
    pub vae_lr: f64,
    /// VAE lowest learning rate; a plateau at this rate stops training.
    pub vae_lr_min: f64,
    /// VAE optimiser steps between validations.
    pub vae_eval_every: usize,
    /// Step budget of the VAE stage, unless a plateau at `vae_lr_min` stops it first. The quick
    /// defaults stop there at 5400–6000 steps on the 30-episode demo recordings.
    pub vae_max_steps: usize,
    /// Wall-clock guard of the VAE stage in seconds. The step budget decides what is trained,
    /// so that a busy machine trains the same model, only later (the same thread count gives
    /// the same weights); this guard stops a machine far slower than expected, and says so
    /// (`StageStop::Time`).
    pub vae_max_secs: f64,
    /// MDN-RNN mini-batch size in sequences (paper: 32).
    pub mdn_batch: usize,
    /// MDN-RNN training sequence length in transitions (the original: whole episodes, 999).
    pub mdn_seq_len: usize,
    /// MDN-RNN initial learning rate (paper: 1e-3, lowered on plateaus to 1e-4).
    pub mdn_lr: f64,
    /// MDN-RNN lowest learning rate.
    pub mdn_lr_min: f64,
    /// MDN-RNN steps between validations (500: with ~8 ms steps on the CPU kernels, 100 let
    /// the noise of the validation error trigger the plateau schedule after a few hundred steps).
    pub mdn_eval_every: usize,
    /// Step budget of the MDN-RNN stage (12 000: what a quiet 2-core VM ran in the 150 s that
    /// used to be its time budget).
    pub mdn_max_steps: usize,
    /// Wall-clock guard of the MDN-RNN stage in seconds (see `vae_max_secs`).
    pub mdn_max_secs: f64,
    /// Gradient value clip of the MDN-RNN (paper: 1.0).
    pub mdn_clip_value: f32,
    /// Latents the MDN-RNN trains on (the original: `sampled`; the CPU default: `mean`).
    pub mdn_latents: MdnLatents,
    /// Validations without improvement before the learning rate is divided by 10.
    pub patience: usize,
    /// Fraction of episodes held out for validation.
    pub val_fraction: f64,
    /// Maximum number of validation frames for the VAE validation MSE.
    pub vae_val_frames: usize,
    /// Seed of shuffling, splits and sampling.
    pub seed: u64,
    /// MiB of preprocessed training frames held in memory; recordings larger than this are
    /// streamed (`data::FramePool`; 1024 MiB holds 50 CR episodes of 1001 frames at 84×84).
    pub frame_pool_mib: usize,
}

impl Default for TrainConfig {
    fn default() -> Self {
        TrainConfig {
            vae_batch: 32,
            vae_lr: 1e-3,
            vae_lr_min: 1e-5,
            vae_eval_every: 100,
            vae_max_steps: 8_000,
            vae_max_secs: 900.0,
            mdn_batch: 32,
            mdn_seq_len: 32,
            mdn_lr: 1e-3,
            mdn_lr_min: 1e-4,
            mdn_eval_every: 500,
            mdn_max_steps: 12_000,
            mdn_max_secs: 600.0,
            mdn_clip_value: 1.0,
            mdn_latents: MdnLatents::Mean,
            patience: 3,
            val_fraction: 0.1,
            vae_val_frames: 512,
            seed: 0,
            frame_pool_mib: 1024,
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_detail_term_is_checked_and_leaves_manifests_without_it_unchanged() {
        let quick = ArchConfig::quick();
        assert!(
            !serde_json::to_string(&quick)
                .expect("json")
                .contains("detail")
        );
        let mut a = quick.clone();
        a.vae.detail = Some(Detail {
            kernel: 7,
            weight: 10.0,
        });
        a.validate().expect("valid");
        let back: ArchConfig =
            serde_json::from_str(&serde_json::to_string(&a).expect("json")).expect("parse");
        assert_eq!(back, a);
        assert!(quick.mismatch(&a).expect("differs").contains("detail"));
        for (kernel, weight) in [(6, 1.0), (85, 1.0), (7, -1.0), (7, f32::NAN)] {
            a.vae.detail = Some(Detail { kernel, weight });
            let e = a.validate().expect_err("refused");
            assert!(e.contains("vae.detail"), "{e}");
        }
    }

    #[test]
    fn presets_are_consistent_and_match_the_paper_shapes() {
        for name in ArchConfig::PRESETS {
            let a = ArchConfig::preset(name).expect("preset");
            a.validate().unwrap_or_else(|e| panic!("{name}: {e}"));
        }
        assert_eq!(ArchConfig::cr().vae.encoder_output_chw(), Ok([384, 2, 2]));
        assert_eq!(ArchConfig::ocr().vae.encoder_output_chw(), Ok([1024, 4, 4]));
        assert_eq!(
            ArchConfig::vae64().vae.encoder_output_chw(),
            Ok([256, 2, 2])
        );
        assert_eq!(ArchConfig::cr().vae.flat_len(), Ok(1536));
    }

    #[test]
    fn a_focus_weighs_its_rectangle_and_bad_ones_are_refused() {
        let f = Focus {
            x0: 0.25,
            x1: 0.75,
            y0: 0.5,
            y1: 1.0,
            weight: 4.0,
        };
        let w = f.pixel_weights(4);
        // Columns 1-2 of rows 2-3 are inside.
        let want = [
            1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 1.0, 4.0, 4.0, 1.0, 1.0, 4.0, 4.0, 1.0,
        ];
        assert_eq!(w, want);
        assert_eq!(f.validate(), Ok(()));
        let bad = Focus { x1: 0.2, ..f };
        assert!(bad.validate().expect_err("x1 < x0").contains("x0 < x1"));
        let bad = Focus { weight: 0.0, ..f };
        assert!(bad.validate().expect_err("weight 0").contains("positive"));
        let mut a = ArchConfig::cr();
        a.vae.focus = Some(Focus { y1: 1.5, ..f });
        assert!(a.validate().is_err());
        // No focus: nothing is written, so the existing presets' manifests are unchanged.
        let json = serde_json::to_string(&ArchConfig::cr()).expect("json");
        assert!(!json.contains("focus"), "{json}");
    }

    #[test]
    fn mismatch_names_the_first_differing_field() {
        let a = ArchConfig::cr();
        assert_eq!(a.mismatch(&ArchConfig::cr()), None);
        let m = a.mismatch(&ArchConfig::quick()).expect("differs");
        assert!(
            m.contains("vae.encoder[0].out_channels: checkpoint 24, requested 8"),
            "{m}"
        );
        assert!(
            m.contains("mdn.hidden: checkpoint 256, requested 128"),
            "{m}"
        );
        let mut b = ArchConfig::cr();
        b.mdn.hidden = 512;
        assert_eq!(
            a.mismatch(&b).as_deref(),
            Some("mdn.hidden: checkpoint 256, requested 512")
        );
    }
}
