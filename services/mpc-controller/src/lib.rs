//! Sample-based MPC through the world model and the reward model, and its deployment: the
//! paper's candidates, the planner, the controller, the policies, the watchdog and the
//! real-time loop's bookkeeping. Evaluation is the `dropj-eval` crate's (`eval/`).
pub mod args;
pub mod candidates;
pub mod controller;
pub mod deploy;
pub mod error;
pub mod pixelrule;
pub mod planner;
pub mod policy;
pub use error::MpcError;
