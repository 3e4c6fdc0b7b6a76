//! dropj world model (issue 5): the VAE and MDN-RNN on burn (flex CPU backend by default,
//! wgpu behind the `wgpu` feature), their losses, checkpoints, training, evaluation, sheets
//! and plots, and the dream environment that drives the model like the simulator.
//!
//! Everything here is testable without the bus: `service.rs` holds the service's request
//! handling and sessions; the binary `dropj-world-model` parses arguments, wires `serve` to
//! the bus (feature `service`) and calls into this library.

pub mod checkpoint;
pub mod config;
pub mod data;
#[cfg(feature = "recordings")]
pub mod dataset_io;
pub mod dream;
pub mod engine;
pub mod eval;
pub mod fast;
pub mod mdn;
pub mod mirror;
pub mod model;
pub mod service;
pub mod sheets;
pub mod train;
pub mod vae;

pub use config::{ArchConfig, TrainConfig};
pub use model::{StepMode, WorldModel, WorldModelState};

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
