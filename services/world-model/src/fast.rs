//! The CPU training engine: `dropj-kernels`' hand-derived losses and gradients of the VAE and
//! the MDN-RNN, with Adam, driven from `train.rs`.
//!
//! The burn modules stay the model of record (inference, the dream env, the service,
//! checkpoints and the GPU path all use them); an engine copies their weights into flat
//! vectors in burn's layouts, takes optimiser steps on the CPU, and copies the weights back
//! whenever the trainer validates or saves. The gradients are the ones burn's autodiff gives
//! for the same batch (test `kernels_match_burn` below); only the speed differs
//! (BENCHMARKS.md).

use std::collections::HashMap;
use std::path::Path;

use burn::module::Param;
use burn::prelude::*;
use dropj_kernels::adam::Adam;
use dropj_kernels::mdn::{MdnBatch, MdnNet, MdnSpec};
use dropj_kernels::vae::{ConvLayer, VaeLossValue, VaeNet, VaeScratch, VaeSpec};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::config::{ConvSpec, MdnConfig, VaeConfig};
use crate::mdn::MdnRnn;
use crate::model::read_vec_n;
use crate::vae::Vae;

/// Which code computes the training gradients.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Engine {
    /// `dropj-kernels` on the CPU unless a GPU was asked for, burn's autodiff otherwise.
    #[default]
    Auto,
    /// `dropj-kernels` (CPU, hand-derived gradients; 2.6–9× faster than burn's CPU backend).
    Kernels,
    /// burn's autodiff on the model's device (the GPU path).
    Burn,
}

impl Engine {
    /// Resolves `Auto` for a run on the GPU (`gpu`) or the CPU.
    pub fn resolve(self, gpu: bool) -> Engine {
        match self {
            Engine::Auto if gpu => Engine::Burn,
            Engine::Auto => Engine::Kernels,
            e => e,
        }
    }
}

/// Errors moving weights or optimiser state between burn and the kernels.
#[derive(Debug, thiserror::Error)]
pub enum FastError {
    /// The kernels refused the architecture or a batch.
    #[error(transparent)]
    Kernel(#[from] dropj_kernels::KernelError),
    /// A burn parameter is missing or has another shape than the kernels expect.
    #[error("parameter {0}")]
    Param(String),
    /// Reading a tensor failed.
    #[error("reading {name}: {why}")]
    Read {
        /// The parameter.
        name: String,
        /// The cause.
        why: String,
    },
    /// Optimiser state file problem.
    #[error("optimiser state {path}: {why}")]
    State {
        /// The file.
        path: String,
        /// The cause.
        why: String,
    },
}

fn layer(c: &ConvSpec) -> ConvLayer {
    ConvLayer {
        out_channels: c.out_channels,
        kernel: c.kernel,
        stride: c.stride,
        padding: c.padding,
    }
}

/// The kernels' view of a VAE config.
pub fn vae_spec(cfg: &VaeConfig) -> VaeSpec {
    VaeSpec {
        input_size_px: cfg.input_size_px,
        z_dim: cfg.z_dim,
        encoder: cfg.encoder.iter().map(layer).collect(),
        decoder_input_chw: cfg.decoder_input_chw,
        decoder: cfg.decoder.iter().map(layer).collect(),
        kl_floor_nats: cfg.kl_tolerance * cfg.z_dim as f32,
    }
}

/// The kernels' view of an MDN-RNN config.
pub fn mdn_spec(cfg: &MdnConfig) -> MdnSpec {
    MdnSpec {
        z_dim: cfg.z_dim,
        action_dim: cfg.action_dim,
        hidden: cfg.hidden,
        mixtures: cfg.mixtures,
        residual: cfg.residual,
    }
}

/// A named parameter of a burn module, by reference (tensors of rank 1, 2 or 4).
enum ParamRef<'a> {
    R1(&'a Param<Tensor<1>>),
    R2(&'a Param<Tensor<2>>),
    R4(&'a Param<Tensor<4>>),
}

/// The same, by value, for replacing.
enum ParamMut<'a> {
    R1(&'a mut Param<Tensor<1>>),
    R2(&'a mut Param<Tensor<2>>),
    R4(&'a mut Param<Tensor<4>>),
}

/// The lookups by name, written once for shared and once for unique references: `$r` is
/// `ParamRef` or `ParamMut`, `$get` / `$opt` the matching `get` / `get_mut` and
/// `as_ref` / `as_mut`, `$($m)?` the optional `mut`.
macro_rules! lookups {
    ($vae_fn:ident, $mdn_fn:ident, $r:ident, $get:ident, $opt:ident $(, $m:tt)?) => {
        fn $vae_fn<'a>(vae: &'a $($m)? Vae, name: &str) -> Result<$r<'a>, FastError> {
            let missing = || FastError::Param(format!("{name}: not in the VAE"));
            let no_bias = || FastError::Param(format!("{name}: the layer has no bias"));
            let parts: Vec<&str> = name.split('.').collect();
            match parts.as_slice() {
                [group @ ("encoder" | "decoder"), i, what] => {
                    let i: usize = i.parse().map_err(|_| missing())?;
                    let (w, b) = if *group == "encoder" {
                        let l = vae.encoder.$get(i).ok_or_else(missing)?;
                        (& $($m)? l.weight, & $($m)? l.bias)
                    } else {
                        let l = vae.decoder.$get(i).ok_or_else(missing)?;
                        (& $($m)? l.weight, & $($m)? l.bias)
                    };
                    match *what {
                        "weight" => Ok($r::R4(w)),
                        "bias" => b.$opt().map($r::R1).ok_or_else(no_bias),
                        _ => Err(missing()),
                    }
                }
                [lin @ ("fc_mu" | "fc_log_var" | "dec_fc"), what] => {
                    let l = match *lin {
                        "fc_mu" => & $($m)? vae.fc_mu,
                        "fc_log_var" => & $($m)? vae.fc_log_var,
                        _ => & $($m)? vae.dec_fc,
                    };
                    match *what {
                        "weight" => Ok($r::R2(& $($m)? l.weight)),
                        "bias" => l.bias.$opt().map($r::R1).ok_or_else(no_bias),
                        _ => Err(missing()),
                    }
                }
                _ => Err(missing()),
            }
        }

        fn $mdn_fn<'a>(mdn: &'a $($m)? MdnRnn, name: &str) -> Result<$r<'a>, FastError> {
            let missing = || FastError::Param(format!("{name}: not in the MDN-RNN"));
            let no_bias = || FastError::Param(format!("{name}: the layer has no bias"));
            let (lin, what) = name.split_once('.').ok_or_else(missing)?;
            let l = match lin {
                "lstm_ih" => & $($m)? mdn.lstm_ih,
                "lstm_hh" => & $($m)? mdn.lstm_hh,
                "head" => & $($m)? mdn.head,
                _ => return Err(missing()),
            };
            match what {
                "weight" => Ok($r::R2(& $($m)? l.weight)),
                "bias" => l.bias.$opt().map($r::R1).ok_or_else(no_bias),
                _ => Err(missing()),
            }
        }
    };
}

lookups!(vae_param, mdn_param, ParamRef, get, as_ref);
lookups!(vae_param_mut, mdn_param_mut, ParamMut, get_mut, as_mut, mut);

/// Copies one parameter to `out`, checking burn's shape against the kernels' slot.
fn read_param(
    p: ParamRef<'_>,
    name: &str,
    shape: &[usize],
    out: &mut [f32],
) -> Result<(), FastError> {
    let (dims, v) = match p {
        ParamRef::R1(p) => (p.val().dims().to_vec(), read_vec_n(p.val())),
        ParamRef::R2(p) => (p.val().dims().to_vec(), read_vec_n(p.val())),
        ParamRef::R4(p) => (p.val().dims().to_vec(), read_vec_n(p.val())),
    };
    if dims != shape {
        return Err(FastError::Param(format!(
            "{name}: burn has shape {dims:?}, the kernels expect {shape:?}"
        )));
    }
    let v = v.map_err(|e| FastError::Read {
        name: name.into(),
        why: e.to_string(),
    })?;
    out.copy_from_slice(&v);
    Ok(())
}

fn put<const D: usize>(p: &mut Param<Tensor<D>>, data: &[f32]) {
    let old = p.clone();
    *p = old.map(|t| {
        let (shape, device) = (t.shape(), t.device());
        Tensor::from_data(TensorData::new(data.to_vec(), shape), &device)
    });
}

fn write_param(p: ParamMut<'_>, data: &[f32]) {
    match p {
        ParamMut::R1(p) => put(p, data),
        ParamMut::R2(p) => put(p, data),
        ParamMut::R4(p) => put(p, data),
    }
}

/// Flat parameters of `vae` in `net`'s order.
pub fn vae_params(vae: &Vae, net: &VaeNet) -> Result<Vec<f32>, FastError> {
    let mut flat = vec![0f32; net.param_count()];
    for s in net.slots() {
        let p = vae_param(vae, &s.name)?;
        read_param(p, &s.name, &s.shape, &mut flat[s.range()])?;
    }
    Ok(flat)
}

/// Writes flat parameters (in `net`'s order) into `vae`, keeping parameter ids.
pub fn set_vae_params(vae: &mut Vae, net: &VaeNet, flat: &[f32]) -> Result<(), FastError> {
    for s in net.slots() {
        write_param(vae_param_mut(vae, &s.name)?, &flat[s.range()]);
    }
    Ok(())
}

/// Flat parameters of `mdn` in `net`'s order.
pub fn mdn_params(mdn: &MdnRnn, net: &MdnNet) -> Result<Vec<f32>, FastError> {
    let mut flat = vec![0f32; net.param_count()];
    for s in net.slots() {
        let p = mdn_param(mdn, &s.name)?;
        read_param(p, &s.name, &s.shape, &mut flat[s.range()])?;
    }
    Ok(flat)
}

/// Writes flat parameters (in `net`'s order) into `mdn`, keeping parameter ids.
pub fn set_mdn_params(mdn: &mut MdnRnn, net: &MdnNet, flat: &[f32]) -> Result<(), FastError> {
    for s in net.slots() {
        write_param(mdn_param_mut(mdn, &s.name)?, &flat[s.range()]);
    }
    Ok(())
}

fn save_adam(adam: &Adam, path: &Path) -> Result<(), FastError> {
    let err = |why: String| FastError::State {
        path: path.display().to_string(),
        why,
    };
    let bytes = |v: &[f32]| -> Vec<u8> { v.iter().flat_map(|x| x.to_le_bytes()).collect() };
    let (m, v) = (bytes(&adam.m), bytes(&adam.v));
    let n = adam.m.len();
    let views = vec![
        (
            "m",
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![n], &m)
                .map_err(|e| err(e.to_string()))?,
        ),
        (
            "v",
            safetensors::tensor::TensorView::new(safetensors::Dtype::F32, vec![n], &v)
                .map_err(|e| err(e.to_string()))?,
        ),
    ];
    let meta = HashMap::from([
        ("format".to_string(), "dropj-kernels-adam".to_string()),
        ("t".to_string(), adam.t.to_string()),
    ]);
    let tmp = path.with_extension("tmp");
    safetensors::serialize_to_file(views, Some(meta), &tmp).map_err(|e| err(e.to_string()))?;
    std::fs::rename(&tmp, path).map_err(|e| err(e.to_string()))
}

/// [`load_adam`] when `path` exists and its step count is the checkpoint's `steps`; otherwise
/// the state stays fresh, with a warning saying why (the stage was trained with the burn
/// engine, or the process was killed between saving the weights and the moments).
fn load_adam_if_present(adam: &mut Adam, path: &Path, steps: usize) -> Result<(), FastError> {
    if !path.exists() {
        tracing::warn!(
            "{}: no kernels Adam state (trained with --engine burn?); fresh moments",
            path.display()
        );
        return Ok(());
    }
    let fresh = adam.clone();
    load_adam(adam, path)?;
    if adam.t != steps as u64 {
        tracing::warn!(
            "{}: Adam state is from step {}, the checkpoint from step {steps}; fresh moments",
            path.display(),
            adam.t
        );
        *adam = fresh;
    }
    Ok(())
}

fn load_adam(adam: &mut Adam, path: &Path) -> Result<(), FastError> {
    let err = |why: String| FastError::State {
        path: path.display().to_string(),
        why,
    };
    let buf = std::fs::read(path).map_err(|e| err(e.to_string()))?;
    let st = safetensors::SafeTensors::deserialize(&buf).map_err(|e| err(e.to_string()))?;
    let (_, meta) =
        safetensors::SafeTensors::read_metadata(&buf).map_err(|e| err(e.to_string()))?;
    let t: u64 = meta
        .metadata()
        .as_ref()
        .and_then(|m| m.get("t"))
        .and_then(|t| t.parse().ok())
        .ok_or_else(|| err("no step count".into()))?;
    let read = |name: &str| -> Result<Vec<f32>, FastError> {
        let view = st.tensor(name).map_err(|e| err(e.to_string()))?;
        if view.dtype() != safetensors::Dtype::F32 || view.shape() != [adam.m.len()] {
            return Err(err(format!(
                "{name}: {:?} {:?}, expected F32 [{}] (another architecture?)",
                view.dtype(),
                view.shape(),
                adam.m.len()
            )));
        }
        Ok(view
            .data()
            .chunks_exact(4)
            .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
            .collect())
    };
    let (m, v) = (read("m")?, read("v")?);
    adam.m = m;
    adam.v = v;
    adam.t = t;
    Ok(())
}

/// VAE training on the kernels: weights, gradient buffer, Adam state and the ε stream.
pub struct VaeEngine {
    net: VaeNet,
    params: Vec<f32>,
    grad: Vec<f32>,
    adam: Adam,
    scratch: VaeScratch,
    rng: ChaCha8Rng,
    x: Vec<f32>,
    eps: Vec<f32>,
}

impl VaeEngine {
    /// Starts from `vae`'s current weights with fresh Adam state.
    pub fn new(cfg: &VaeConfig, vae: &Vae, seed: u64) -> Result<VaeEngine, FastError> {
        let net = VaeNet::new(vae_spec(cfg))?;
        let params = vae_params(vae, &net)?;
        let n = params.len();
        Ok(VaeEngine {
            net,
            params,
            grad: vec![0.0; n],
            adam: Adam::new(n, None),
            scratch: VaeScratch::default(),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x7661_6531),
            x: Vec::new(),
            eps: Vec::new(),
        })
    }

    /// One Adam step on a batch of rgb8 HWC frames of the model's size; returns the loss
    /// before the step.
    pub fn step(&mut self, frames: &[&[u8]], lr: f64) -> Result<VaeLossValue, FastError> {
        let size = self.net.spec().input_size_px;
        crate::data::frames_to_nchw_into(frames, size, &mut self.x);
        let d = self.net.spec().z_dim;
        self.eps.clear();
        self.eps
            .extend((0..frames.len() * d).map(|_| crate::mdn::standard_normal(&mut self.rng)));
        let loss = self.net.loss_and_grad(
            &self.params,
            &self.x,
            &self.eps,
            &mut self.grad,
            &mut self.scratch,
        )?;
        self.adam.step(&mut self.params, &self.grad, lr as f32);
        Ok(loss)
    }

    /// Copies the current weights into `vae`.
    pub fn store(&self, vae: &mut Vae) -> Result<(), FastError> {
        set_vae_params(vae, &self.net, &self.params)
    }

    /// Saves the Adam state (for `--resume`).
    pub fn save_state(&self, path: &Path) -> Result<(), FastError> {
        save_adam(&self.adam, path)
    }

    /// Loads the Adam state written by [`VaeEngine::save_state`] if it belongs to a checkpoint at
    /// `steps` optimiser steps (otherwise keeps fresh state and warns).
    pub fn load_state(&mut self, path: &Path, steps: usize) -> Result<(), FastError> {
        load_adam_if_present(&mut self.adam, path, steps)
    }
}

/// MDN-RNN training on the kernels: weights, gradient buffer and Adam state (value clipping
/// as the burn path).
pub struct MdnEngine {
    net: MdnNet,
    params: Vec<f32>,
    grad: Vec<f32>,
    adam: Adam,
}

impl MdnEngine {
    /// Starts from `mdn`'s current weights with fresh Adam state.
    pub fn new(cfg: &MdnConfig, mdn: &MdnRnn, clip_value: f32) -> Result<MdnEngine, FastError> {
        let net = MdnNet::new(mdn_spec(cfg))?;
        let params = mdn_params(mdn, &net)?;
        let n = params.len();
        Ok(MdnEngine {
            net,
            params,
            grad: vec![0.0; n],
            adam: Adam::new(n, Some(clip_value)),
        })
    }

    /// One Adam step on a batch (host arrays as `mdn_batch` builds them); returns the loss
    /// before the step.
    pub fn step(&mut self, batch: &MdnBatch<'_>, lr: f64) -> Result<f32, FastError> {
        let loss = self
            .net
            .loss_and_grad(&self.params, batch, &mut self.grad)?;
        self.adam.step(&mut self.params, &self.grad, lr as f32);
        Ok(loss)
    }

    /// Copies the current weights into `mdn`.
    pub fn store(&self, mdn: &mut MdnRnn) -> Result<(), FastError> {
        set_mdn_params(mdn, &self.net, &self.params)
    }

    /// Saves the Adam state (for `--resume`).
    pub fn save_state(&self, path: &Path) -> Result<(), FastError> {
        save_adam(&self.adam, path)
    }

    /// Loads the Adam state written by [`MdnEngine::save_state`] if it belongs to a checkpoint at
    /// `steps` optimiser steps (otherwise keeps fresh state and warns).
    pub fn load_state(&mut self, path: &Path, steps: usize) -> Result<(), FastError> {
        load_adam_if_present(&mut self.adam, path, steps)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::config::ArchConfig;
    use crate::mdn::{LstmState, mdn_loss};
    use burn::tensor::Distribution;

    fn grad_of(p: ParamRef<'_>, grads: &burn::tensor::Gradients) -> Vec<f32> {
        let g = match p {
            ParamRef::R1(p) => p.val().grad(grads).map(read_vec_n),
            ParamRef::R2(p) => p.val().grad(grads).map(read_vec_n),
            ParamRef::R4(p) => p.val().grad(grads).map(read_vec_n),
        };
        g.expect("burn has a gradient").expect("readable")
    }

    /// Per tensor: relative L2 error ≤ 1e-3, and every element within 2 % of the tensor's
    /// largest gradient. (Element-wise alone is too strict: an activation within rounding of
    /// zero can fall on the other side of a ReLU in one of the two engines and move a few
    /// first-layer gradients; a wrong factor anywhere moves the L2 error by far more.)
    fn assert_tensor_close(name: &str, ours: &[f32], burn: &[f32]) {
        assert_eq!(ours.len(), burn.len(), "{name}: lengths");
        let scale = burn.iter().fold(0f32, |m, v| m.max(v.abs()));
        let (mut diff2, mut norm2) = (0f64, 0f64);
        for (i, (a, b)) in ours.iter().zip(burn).enumerate() {
            assert!(
                (a - b).abs() <= 2e-2 * scale + 1e-6,
                "{name}[{i}]: kernels {a} vs burn {b} (max |burn| {scale})"
            );
            diff2 += f64::from(a - b).powi(2);
            norm2 += f64::from(*b).powi(2);
        }
        let rel = (diff2 / norm2.max(1e-30)).sqrt();
        assert!(
            rel <= 1e-3 || norm2 < 1e-20,
            "{name}: relative L2 error {rel:.2e}"
        );
    }

    #[test]
    fn kernels_match_burn_on_the_vae() {
        let ad = Device::flex().autodiff();
        ad.seed(5);
        let arch = ArchConfig::quick();
        let vae = Vae::new(&arch.vae, &ad).expect("vae");
        let (n, s, d) = (3, arch.vae.input_size_px, arch.vae.z_dim);
        let x = Tensor::<4>::random([n, 3, s, s], Distribution::Default, &ad);
        let eps = Tensor::<2>::random([n, d], Distribution::Normal(0.0, 1.0), &ad);
        let out = vae.forward_with_eps(x.clone(), eps.clone());
        let loss = vae.loss(&out, x.clone());
        let burn_loss: f32 = loss.total.clone().into_scalar();
        let grads = loss.total.backward();

        let net = VaeNet::new(vae_spec(&arch.vae)).expect("net");
        let params = vae_params(&vae, &net).expect("params");
        let xv = read_vec_n(x).expect("x");
        let ev = read_vec_n(eps).expect("eps");
        let mut g = vec![0f32; net.param_count()];
        let ours = net
            .loss_and_grad(&params, &xv, &ev, &mut g, &mut VaeScratch::default())
            .expect("fits");
        assert!(
            (ours.total - burn_loss).abs() < 1e-4 * burn_loss.abs(),
            "loss: kernels {} vs burn {burn_loss}",
            ours.total
        );
        for slot in net.slots() {
            let want = grad_of(vae_param(&vae, &slot.name).expect("param"), &grads);
            assert_tensor_close(&slot.name, &g[slot.range()], &want);
        }
    }

    #[test]
    fn kernels_match_burn_on_the_mdn_rnn_with_and_without_residual_means() {
        for residual in [false, true] {
            let ad = Device::flex().autodiff();
            ad.seed(6);
            let mut cfg = ArchConfig::quick().mdn;
            cfg.hidden = 24;
            cfg.residual = residual;
            let mdn = MdnRnn::new(&cfg, &ad);
            let (b, t, d) = (3, 6, cfg.z_dim);
            let z = Tensor::<3>::random([b, t, d], Distribution::Normal(0.0, 1.0), &ad);
            let a = Tensor::<3>::random([b, t, 3], Distribution::Default, &ad);
            let y = Tensor::<3>::random([b, t, d], Distribution::Normal(0.0, 1.0), &ad);
            let mut mask = vec![1f32; b * t];
            mask[t - 1] = 0.0;
            mask[2 * t - 2] = 0.0;
            mask[2 * t - 1] = 0.0;
            let mask_t = Tensor::<2>::from_data(TensorData::new(mask.clone(), [b, t]), &ad);
            let (p, _) =
                mdn.forward_seq(z.clone(), a.clone(), LstmState::zeros(b, cfg.hidden, &ad));
            let loss = mdn_loss(&p, y.clone(), mask_t);
            let burn_loss: f32 = loss.clone().into_scalar();
            let grads = loss.backward();

            let net = MdnNet::new(mdn_spec(&cfg)).expect("net");
            let params = mdn_params(&mdn, &net).expect("params");
            let (zv, av, yv) = (
                read_vec_n(z).expect("z"),
                read_vec_n(a).expect("a"),
                read_vec_n(y).expect("y"),
            );
            let batch = MdnBatch {
                b,
                t,
                z: &zv,
                a: &av,
                target: &yv,
                mask: &mask,
            };
            let mut g = vec![0f32; net.param_count()];
            let ours = net.loss_and_grad(&params, &batch, &mut g).expect("fits");
            assert!(
                (ours - burn_loss).abs() < 1e-4 * burn_loss.abs().max(1.0),
                "residual {residual}: loss kernels {ours} vs burn {burn_loss}"
            );
            for slot in net.slots() {
                let want = grad_of(mdn_param(&mdn, &slot.name).expect("param"), &grads);
                assert_tensor_close(&slot.name, &g[slot.range()], &want);
            }
        }
    }

    #[test]
    fn twenty_adam_steps_on_the_kernels_follow_burns_trajectory() {
        use burn::grad_clipping::GradientClippingConfig;
        use burn::optim::{AdamConfig, GradientsParams};
        let ad = Device::flex().autodiff();
        ad.seed(7);
        let mut cfg = ArchConfig::quick().mdn;
        cfg.hidden = 24;
        let mut mdn = MdnRnn::new(&cfg, &ad);
        let net = MdnNet::new(mdn_spec(&cfg)).expect("net");
        let mut engine = MdnEngine::new(&cfg, &mdn, 1.0).expect("engine");
        let mut optim = AdamConfig::new()
            .with_grad_clipping(Some(GradientClippingConfig::Value(1.0)))
            .init();
        let (b, t, d) = (4, 8, cfg.z_dim);
        let mut losses = Vec::new();
        for step in 0..20 {
            let z = Tensor::<3>::random([b, t, d], Distribution::Normal(0.0, 1.0), &ad);
            let a = Tensor::<3>::random([b, t, 3], Distribution::Default, &ad);
            // targets near the inputs, as at 50 Hz, so the model has something to learn
            let y = z.clone() + Tensor::<3>::random([b, t, d], Distribution::Normal(0.0, 0.1), &ad);
            let mask = vec![1f32; b * t];
            let (zv, av, yv) = (
                read_vec_n(z.clone()).expect("z"),
                read_vec_n(a.clone()).expect("a"),
                read_vec_n(y.clone()).expect("y"),
            );
            let ours = engine
                .step(
                    &MdnBatch {
                        b,
                        t,
                        z: &zv,
                        a: &av,
                        target: &yv,
                        mask: &mask,
                    },
                    1e-2,
                )
                .expect("step");
            let mask_t = Tensor::<2>::ones([b, t], &ad);
            let (p, _) = mdn.forward_seq(z, a, LstmState::zeros(b, cfg.hidden, &ad));
            let loss = mdn_loss(&p, y, mask_t);
            let theirs: f32 = loss.clone().into_scalar();
            let grads = GradientsParams::from_grads(loss.backward(), &mdn);
            mdn = optim.step(1e-2, mdn, grads);
            assert!(
                (ours - theirs).abs() < 2e-3 * theirs.abs().max(1.0),
                "step {step}: kernels loss {ours} vs burn {theirs}"
            );
            losses.push(theirs);
        }
        assert!(
            losses[19] < losses[0],
            "training lowers the loss: {losses:?}"
        );
        let ours = engine.params.clone();
        let theirs = mdn_params(&mdn, &net).expect("params");
        assert_tensor_close("params after 20 steps", &ours, &theirs);
    }

    #[test]
    fn weights_round_trip_between_burn_and_the_kernels() {
        let dev = Device::flex();
        let arch = ArchConfig::quick();
        let mut vae = Vae::new(&arch.vae, &dev).expect("vae");
        let net = VaeNet::new(vae_spec(&arch.vae)).expect("net");
        let p: Vec<f32> = (0..net.param_count())
            .map(|i| (i % 97) as f32 * 1e-3)
            .collect();
        set_vae_params(&mut vae, &net, &p).expect("set");
        assert_eq!(vae_params(&vae, &net).expect("get"), p);
        let mut mdn = MdnRnn::new(&arch.mdn, &dev);
        let mnet = MdnNet::new(mdn_spec(&arch.mdn)).expect("net");
        let q: Vec<f32> = (0..mnet.param_count())
            .map(|i| (i % 89) as f32 * 1e-3)
            .collect();
        set_mdn_params(&mut mdn, &mnet, &q).expect("set");
        assert_eq!(mdn_params(&mdn, &mnet).expect("get"), q);
    }

    #[test]
    fn adam_state_survives_a_save_and_load_and_refuses_another_size() {
        let dir = std::env::temp_dir().join(format!("dropj-adam-{}", std::process::id()));
        std::fs::create_dir_all(&dir).expect("dir");
        let path = dir.join("adam.safetensors");
        let mut a = Adam::new(5, Some(1.0));
        let mut p = vec![0.5f32; 5];
        a.step(&mut p, &[0.1, -0.2, 0.3, 2.0, 0.0], 1e-3);
        save_adam(&a, &path).expect("save");
        let mut b = Adam::new(5, Some(1.0));
        load_adam(&mut b, &path).expect("load");
        assert_eq!(a, b);
        let mut c = Adam::new(6, None);
        let e = load_adam(&mut c, &path).expect_err("other size");
        assert!(e.to_string().contains("another architecture"), "{e}");
        std::fs::remove_dir_all(&dir).ok();
    }
}
