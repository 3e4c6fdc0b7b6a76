//! `dropj eval`: the evaluation lab of *Learning Safe Agent Behaviour from Human Preferences and
//! Justifications via World Models* (§1.3 of the reference: return and the grass, chuckhole
//! and car rates on seeded tracks, with the paper's significance tests). Each method drives the
//! same tracks of a lockstep simulator and is recorded to MCAP; the baselines (constant,
//! random, the scripted driver) are always in the table; `--diagnose` separates planner, world
//! model and reward with an in-process copy of the simulator. This is the only crate that links
//! the simulator in-process; the deployed controller (`dropj-mpc-controller`) does not.
//!
//! The library is bus-free: [`runner`] (an episode against any [`runner::EnvClient`]),
//! [`method`], [`table`], [`diagnose`] and the run's steps in [`run`]; the binary's `bus.rs`
//! is the lockstep client over the bus.

pub mod args;
pub mod diagnose;
pub mod error;
pub mod method;
pub mod run;
pub mod runner;
pub mod table;
