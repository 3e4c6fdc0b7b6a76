//! The CPU training engine: `dropj-kernels`' hand-derived losses and gradients of the VAE and
//! the MDN-RNN, with the kernels' Adam, as one [`KernelsEngine`] for either network (the
//! [`StageEngine`] that `train.rs` uses unless `--engine burn`).
//!
//! The burn modules stay the model of record (inference, the dream env, the service,
//! checkpoints and the GPU path all use them); the engine copies their weights into flat
//! vectors in burn's layouts (`mirror.rs`), takes optimiser steps on the CPU, and copies the
//! weights back whenever the trainer validates or saves. The gradients are the ones burn's
//! autodiff gives for the same batch (`services/world-model/tests/parity.rs`); only the speed differs
//! (BENCHMARKS.md). The Adam state is saved next to the checkpoint for `--resume`.

use std::collections::HashMap;
use std::path::Path;

use dropj_kernels::Slot;
use dropj_kernels::adam::Adam;
use dropj_kernels::mdn::MdnNet;
use dropj_kernels::vae::{VaeNet, VaeScratch};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

use crate::stage::{
    EngineError, FastError, KernelLoss, MdnHostBatch, Network, StageEngine, VaeBatch,
};
use dropj_model_wm::mdn::MdnRnn;
use dropj_model_wm::mirror;
use dropj_model_wm::vae::Vae;

/// The VAE on the kernels, with its reparameterisation noise (a ChaCha stream of its own) and
/// reused buffers.
pub struct VaeKernels {
    net: VaeNet,
    scratch: VaeScratch,
    rng: ChaCha8Rng,
    x: Vec<f32>,
    eps: Vec<f32>,
}

impl VaeKernels {
    /// The kernels' twin of `vae`; `seed` seeds the ε draws.
    pub fn new(vae: &Vae, seed: u64) -> Result<VaeKernels, FastError> {
        Ok(VaeKernels {
            net: VaeNet::new(mirror::vae_spec(vae)?)?,
            scratch: VaeScratch::default(),
            rng: ChaCha8Rng::seed_from_u64(seed ^ 0x7661_6531),
            x: Vec::new(),
            eps: Vec::new(),
        })
    }
}

impl KernelLoss<Vae> for VaeKernels {
    fn slots(&self) -> &[Slot] {
        self.net.slots()
    }

    fn loss_and_grad(
        &mut self,
        params: &[f32],
        frames: VaeBatch<'_>,
        grad: &mut [f32],
    ) -> Result<f32, FastError> {
        let size = self.net.spec().input_size_px;
        dropj_model_wm::frames::frames_to_nchw_into(&frames, size, &mut self.x);
        let d = self.net.spec().z_dim;
        self.eps.clear();
        self.eps.extend(
            (0..frames.len() * d).map(|_| dropj_model_wm::mdn::standard_normal(&mut self.rng)),
        );
        let loss = self
            .net
            .loss_and_grad(params, &self.x, &self.eps, grad, &mut self.scratch)?;
        Ok(loss.total)
    }
}

impl KernelLoss<MdnRnn> for MdnNet {
    fn slots(&self) -> &[Slot] {
        MdnNet::slots(self)
    }

    fn loss_and_grad(
        &mut self,
        params: &[f32],
        batch: MdnHostBatch,
        grad: &mut [f32],
    ) -> Result<f32, FastError> {
        Ok(MdnNet::loss_and_grad(self, params, &batch.view(), grad)?)
    }
}

/// Training of one network on the kernels: its twin, the flat weights, the gradient buffer
/// and the Adam state (value clipping as [`Network::clip`] says).
pub struct KernelsEngine<N: Network> {
    kernels: N::Kernels,
    params: Vec<f32>,
    grad: Vec<f32>,
    adam: Adam,
}

impl<N: Network> KernelsEngine<N> {
    /// Starts from `net`'s current weights with fresh Adam state (`clip`: element-wise
    /// gradient clipping; `seed`: the twin's noise).
    pub fn new(net: &N, seed: u64, clip: Option<f32>) -> Result<KernelsEngine<N>, FastError> {
        let kernels = net.kernels(seed)?;
        let params = mirror::read_params(net, kernels.slots())?;
        let n = params.len();
        Ok(KernelsEngine {
            kernels,
            params,
            grad: vec![0.0; n],
            adam: Adam::new(n, clip),
        })
    }

    /// One Adam step on `batch`; returns the loss before the step.
    pub fn step(&mut self, batch: N::Batch<'_>, lr: f64) -> Result<f32, FastError> {
        let loss = self
            .kernels
            .loss_and_grad(&self.params, batch, &mut self.grad)?;
        self.adam.step(&mut self.params, &self.grad, lr as f32);
        Ok(loss)
    }

    /// Loads the Adam state saved at `path` if it belongs to a checkpoint at `steps` optimiser
    /// steps (otherwise keeps fresh state and warns).
    pub fn load_state(&mut self, path: &Path, steps: usize) -> Result<(), FastError> {
        load_adam_if_present(&mut self.adam, path, steps)
    }
}

impl<N: Network> StageEngine<N> for KernelsEngine<N> {
    fn step(&mut self, batch: N::Batch<'_>, lr: f64) -> Result<f32, EngineError> {
        Ok(KernelsEngine::step(self, batch, lr)?)
    }

    fn store(&self, net: &mut N) -> Result<(), EngineError> {
        mirror::write_params(net, self.kernels.slots(), &self.params).map_err(FastError::from)?;
        Ok(())
    }

    fn save_state(&self, dir: &Path) -> Result<(), EngineError> {
        Ok(save_adam(&self.adam, &dir.join(N::KERNELS_STATE))?)
    }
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn adam_state_survives_a_save_and_load_and_refuses_another_size() {
        let tmp_dir = tempfile::tempdir().expect("temp dir");
        let dir = tmp_dir.path().to_path_buf();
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
    }
}
