//! The `dropj-reward` app: training the reward models of the `dropj-model-reward` crate from
//! label files or online from the bus ([`online`]: retraining as labels arrive, with the
//! acceptance thresholds), the learning curves ([`curves`]) and the sheet of a model's rewards
//! on dream clips ([`sheet`]). The models themselves (networks, label sets, checkpoints) are
//! `dropj-model-reward`'s, which MPC and ReQueST embed instead of this crate.
//!
//! This library knows nothing of the bus: `serve.rs`, a module of the binary, wires [`online`]
//! to it.

pub mod curves;
pub mod online;
pub mod sheet;
pub mod train;
