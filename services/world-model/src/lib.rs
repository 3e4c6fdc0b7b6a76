//! The dropj world model's app (issue 5): training (the burn and hand-written kernels engines),
//! held-out evaluation, sheets and plots, and the bus service's request handling. The model
//! itself (networks, checkpoints, inference, the dream env) is the `dropj-model-wm` crate,
//! which every consumer of a trained model links instead of this one.
//!
//! Everything here is testable without the bus: `service.rs` holds the service's request
//! handling and sessions; the binary `dropj-world-model` parses arguments, wires `serve` to
//! the bus (feature `service`) and calls into this library.

pub mod arch_file;
pub mod data;
#[cfg(feature = "recordings")]
pub mod dataset_io;
pub mod engine;
pub mod eval;
pub mod fast;
pub mod grads;
pub mod service;
pub mod sheets;
pub mod source;
pub mod stage;
pub mod train;
