//! Who computes a training stage's gradients: one [`StageEngine`] trait, two implementations —
//! [`BurnEngine`] (burn's autodiff on the model's device, the GPU path) and
//! [`KernelsEngine`](crate::fast::KernelsEngine) (`dropj-kernels` on the CPU) — for either
//! network, described once by [`Network`] (its host batch, its burn loss, its kernels twin, its
//! Adam settings and state file names). `train.rs` runs one stage loop over whichever engine
//! [`start`] picked; the burn modules stay the model of record, and an engine hands them its
//! weights at [`StageEngine::store`] (before every validation and at the end of a stage).

use std::path::Path;

use burn::grad_clipping::GradientClippingConfig;
use burn::optim::{AdamConfig, GradientsParams, ModuleOptimizer};
use burn::prelude::*;

use crate::fast::{KernelsEngine, VaeKernels};
pub use crate::stage::{
    EngineError, FastError, KernelLoss, MdnHostBatch, Network, StageEngine, VaeBatch,
};
use dropj_model_wm::checkpoint;
use dropj_model_wm::config::TrainConfig;
use dropj_model_wm::frames::frames_to_tensor;
use dropj_model_wm::mdn::{LstmState, MdnRnn, mdn_loss};
use dropj_model_wm::vae::Vae;

/// Which code computes the training gradients.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, clap::ValueEnum)]
pub enum Engine {
    /// `dropj-kernels` on the CPU unless a GPU was asked for, burn's autodiff otherwise.
    #[default]
    Auto,
    /// `dropj-kernels` (CPU, hand-derived gradients; faster than burn's CPU backend,
    /// BENCHMARKS.md).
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

impl Network for Vae {
    type Batch<'a> = VaeBatch<'a>;
    type Kernels = VaeKernels;
    const BURN_STATE: &'static str = checkpoint::VAE_OPTIM_FILE;
    const KERNELS_STATE: &'static str = checkpoint::VAE_ADAM_FILE;

    fn clip(_: &TrainConfig) -> Option<f32> {
        None
    }

    fn burn_loss(&self, frames: VaeBatch<'_>, device: &Device) -> Tensor<1> {
        let x = frames_to_tensor(&frames, self.size_px, device);
        let out = self.forward(x.clone());
        self.loss(&out, x).total
    }

    fn kernels(&self, seed: u64) -> Result<VaeKernels, FastError> {
        VaeKernels::new(self, seed)
    }
}

impl Network for MdnRnn {
    type Batch<'a> = MdnHostBatch;
    type Kernels = dropj_kernels::mdn::MdnNet;
    const BURN_STATE: &'static str = checkpoint::MDN_OPTIM_FILE;
    const KERNELS_STATE: &'static str = checkpoint::MDN_ADAM_FILE;

    fn clip(cfg: &TrainConfig) -> Option<f32> {
        Some(cfg.mdn_clip_value)
    }

    fn burn_loss(&self, batch: MdnHostBatch, device: &Device) -> Tensor<1> {
        let b = batch.b;
        let (z, a, y, mask) = batch.tensors(device);
        let (p, _) = self.forward_seq(z, a, LstmState::zeros(b, self.hidden, device));
        mdn_loss(&p, y, mask)
    }

    fn kernels(&self, _seed: u64) -> Result<dropj_kernels::mdn::MdnNet, FastError> {
        let spec = dropj_model_wm::mirror::mdn_spec(self).map_err(FastError::from)?;
        Ok(dropj_kernels::mdn::MdnNet::new(spec)?)
    }
}

/// The engine `kind` for `net`, starting from its weights; on a resumed run
/// (`resume_steps` = the stage's steps so far) with the optimiser state saved in `dir`.
/// `device` is the autodiff device burn trains on.
pub fn start<N: Network>(
    kind: Engine,
    net: &N,
    cfg: &TrainConfig,
    dir: &Path,
    resume_steps: Option<usize>,
    device: &Device,
) -> Result<Box<dyn StageEngine<N>>, EngineError> {
    let engine: Box<dyn StageEngine<N>> = match kind {
        Engine::Burn => Box::new(BurnEngine::new(
            net,
            cfg,
            dir,
            resume_steps.is_some(),
            device,
        )?),
        Engine::Kernels | Engine::Auto => {
            let mut e = KernelsEngine::new(net, cfg.seed, N::clip(cfg))?;
            if let Some(steps) = resume_steps.filter(|&s| s > 0) {
                e.load_state(&dir.join(N::KERNELS_STATE), steps)?;
            }
            Box::new(e)
        }
    };
    Ok(engine)
}

/// burn's autodiff and `ModuleOptimizer` (Adam with burn's defaults, value clipping as
/// [`Network::clip`] says) on a copy of the network it trains.
pub struct BurnEngine<N> {
    /// Always `Some` between calls (taken for the optimiser step, which consumes it).
    net: Option<N>,
    optim: ModuleOptimizer,
    device: Device,
}

impl<N: Network> BurnEngine<N> {
    /// Starts from `net`'s weights; `resumed` loads the optimiser state saved in `dir` when
    /// there is one.
    pub fn new(
        net: &N,
        cfg: &TrainConfig,
        dir: &Path,
        resumed: bool,
        device: &Device,
    ) -> Result<BurnEngine<N>, EngineError> {
        let mut optim = AdamConfig::new()
            .with_grad_clipping(N::clip(cfg).map(GradientClippingConfig::Value))
            .init();
        let path = dir.join(N::BURN_STATE);
        if resumed && path.exists() {
            optim = optim.load(&path).map_err(|e| EngineError::Optim {
                path: path.clone(),
                why: format!("{e:?}"),
            })?;
        }
        Ok(BurnEngine {
            net: Some(net.clone()),
            optim,
            device: device.clone(),
        })
    }
}

impl<N: Network> StageEngine<N> for BurnEngine<N> {
    fn step(&mut self, batch: N::Batch<'_>, lr: f64) -> Result<f32, EngineError> {
        let Some(net) = self.net.take() else {
            unreachable!("the network is put back after every step")
        };
        let loss = net.burn_loss(batch, &self.device);
        let grads = GradientsParams::from_grads(loss.backward(), &net);
        self.net = Some(self.optim.step(lr, net, grads));
        Ok(loss.into_scalar())
    }

    fn store(&self, net: &mut N) -> Result<(), EngineError> {
        if let Some(n) = &self.net {
            *net = n.clone();
        }
        Ok(())
    }

    fn save_state(&self, dir: &Path) -> Result<(), EngineError> {
        let path = dir.join(N::BURN_STATE);
        self.optim.save(&path).map_err(|e| EngineError::Optim {
            path,
            why: format!("{e:?}"),
        })
    }
}
