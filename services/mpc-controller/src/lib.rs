//! Sample-based MPC through the world model and the reward model; deployment over the bus and evaluation with the paper's statistics
pub mod candidates;
pub mod controller;
pub mod error;
pub mod hostnet;
pub mod pixelrule;
pub mod planner;
pub use error::MpcError;
pub mod deploy;
pub mod diagnose;
pub mod eval;
pub mod policy;
