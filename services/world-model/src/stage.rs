//! The contracts of a training stage, shared by both engines: a [`Network`] (its host batch,
//! its burn loss, its kernels twin, its Adam settings and state file names), the kernels'
//! [`KernelLoss`], and the [`StageEngine`] that computes its gradients and steps Adam. `engine.rs`
//! holds burn's engine and picks one; `fast.rs` holds the kernels' engine.

use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::prelude::*;

use dropj_kernels::Slot;
use dropj_model_wm::config::TrainConfig;
use dropj_model_wm::mirror::MirrorError;

/// Errors moving weights or optimiser state between burn and the kernels.
#[derive(Debug, thiserror::Error)]
pub enum FastError {
    /// The kernels refused the architecture or a batch.
    #[error(transparent)]
    Kernel(#[from] dropj_kernels::KernelError),
    /// The burn module and the kernels' layout differ (see `mirror.rs`).
    #[error(transparent)]
    Mirror(#[from] MirrorError),
    /// Optimiser state file problem.
    #[error("optimiser state {path}: {why}")]
    State {
        /// The file.
        path: String,
        /// The cause.
        why: String,
    },
}

/// A network's loss and gradient on the kernels, for `N`'s host batches.
pub trait KernelLoss<N: Network> {
    /// The flat parameter layout (burn's table, see `mirror.rs`).
    fn slots(&self) -> &[Slot];
    /// The loss of `batch` at `params`; `grad` is overwritten with its gradient.
    fn loss_and_grad(
        &mut self,
        params: &[f32],
        batch: N::Batch<'_>,
        grad: &mut [f32],
    ) -> Result<f32, FastError>;
}

/// A stage's engine failed.
#[derive(Debug, thiserror::Error)]
pub enum EngineError {
    /// The CPU kernels refused a shape, a state file, or the mirror of the burn module.
    #[error("kernels: {0}")]
    Kernels(#[from] FastError),
    /// burn's optimiser state could not be saved or loaded.
    #[error("optimiser state {path}: {why}")]
    Optim {
        /// The file.
        path: PathBuf,
        /// The cause.
        why: String,
    },
}

/// A network a stage trains, as both engines see it.
pub trait Network: Module + 'static {
    /// One training batch on the host.
    type Batch<'a>;
    /// Its loss and gradient on the kernels.
    type Kernels: KernelLoss<Self> + 'static;
    /// burn's optimiser state file in the checkpoint directory.
    const BURN_STATE: &'static str;
    /// The kernels' Adam state file in the checkpoint directory.
    const KERNELS_STATE: &'static str;
    /// Element-wise gradient clipping before Adam (the same in both engines).
    fn clip(cfg: &TrainConfig) -> Option<f32>;
    /// burn's training loss of `batch` on `device` (the tensor to differentiate).
    fn burn_loss(&self, batch: Self::Batch<'_>, device: &Device) -> Tensor<1>;
    /// The kernels' twin of this module (see `mirror.rs`); `seed` seeds any noise it draws.
    fn kernels(&self, seed: u64) -> Result<Self::Kernels, FastError>;
}

/// A VAE batch: rgb8 HWC frames of the model's size.
pub type VaeBatch<'a> = Vec<&'a [u8]>;

/// One MDN-RNN batch on the host, row-major: inputs z [B, L, d], actions [B, L, 3], targets
/// z_{t+1} [B, L, d], mask [B, L] (1 for a real transition, 0 for padding).
#[derive(Debug, Clone)]
pub struct MdnHostBatch {
    /// Sequences B.
    pub b: usize,
    /// Steps per sequence L.
    pub len: usize,
    /// Latent size d.
    pub d: usize,
    /// Input latents.
    pub zin: Vec<f32>,
    /// Actions.
    pub act: Vec<f32>,
    /// Target latents.
    pub zt: Vec<f32>,
    /// Mask.
    pub mask: Vec<f32>,
}

impl MdnHostBatch {
    /// The kernels' view of it.
    pub fn view(&self) -> dropj_kernels::mdn::MdnBatch<'_> {
        dropj_kernels::mdn::MdnBatch {
            b: self.b,
            t: self.len,
            z: &self.zin,
            a: &self.act,
            target: &self.zt,
            mask: &self.mask,
        }
    }

    /// As tensors on `device`: z, a, targets, mask.
    pub fn tensors(self, device: &Device) -> (Tensor<3>, Tensor<3>, Tensor<3>, Tensor<2>) {
        let (b, len, d) = (self.b, self.len, self.d);
        (
            Tensor::from_data(TensorData::new(self.zin, [b, len, d]), device),
            Tensor::from_data(TensorData::new(self.act, [b, len, 3]), device),
            Tensor::from_data(TensorData::new(self.zt, [b, len, d]), device),
            Tensor::from_data(TensorData::new(self.mask, [b, len]), device),
        )
    }
}

/// Takes optimiser steps for one network and hands the weights to the model of record.
pub trait StageEngine<N: Network> {
    /// One Adam step on `batch` at learning rate `lr`; returns the loss before the step.
    fn step(&mut self, batch: N::Batch<'_>, lr: f64) -> Result<f32, EngineError>;
    /// Makes `net` hold the engine's current weights.
    fn store(&self, net: &mut N) -> Result<(), EngineError>;
    /// Saves the optimiser state into the checkpoint directory `dir` (for `--resume`).
    fn save_state(&self, dir: &Path) -> Result<(), EngineError>;
}
