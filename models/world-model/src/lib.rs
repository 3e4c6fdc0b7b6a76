//! The dropj world model as a model (*Learning Safe Agent Behaviour from Human Preferences and
//! Justifications via World Models*, step 2): the VAE (frames → z) and the MDN-RNN
//! ((h, z, a) → next z) on burn's flex CPU backend (wgpu behind the `wgpu` feature), their
//! losses, the checkpoint format with every refusal, the dream env, the mirror between burn's
//! parameters and the hand-written kernels, the planner's host-side inference path
//! ([`hostnet`]) and the frame ↔ tensor helpers.
//!
//! This is what a consumer of a trained model links. Training, evaluation, sheets and serving
//! are the `dropj-world-model` app's; nothing here knows of the bus, a training engine,
//! autodiff, an optimiser, a command line or a progress bar.

pub mod checkpoint;
pub mod config;
pub mod dream;
pub mod frames;
pub mod hostnet;
pub mod mdn;
pub mod mirror;
pub mod model;
pub mod vae;

pub use config::{ArchConfig, TrainConfig};
pub use model::{ModelError, StepMode, WorldModel, WorldModelState};

use burn::prelude::Device;

/// The compute device: the flex CPU backend, or a wgpu GPU when built with `--features wgpu`
/// and `gpu` is true.
pub fn device(gpu: bool) -> Device {
    #[cfg(feature = "wgpu")]
    if gpu {
        return Device::wgpu(Default::default());
    }
    let _ = gpu;
    Device::flex()
}
