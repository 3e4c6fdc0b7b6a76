//! dropj-simulator: Car Racing (CR) and Obstacle Car Racing (OCR) of the DROPJ paper, fast and
//! deterministic, and the pieces of the simulator service.
//!
//! Library modules: [`track`] (the original generator), [`car`] (car dynamics on rapier2d),
//! [`render`] (reference camera, CPU rasterisers, CR pre-processing), [`config`] (`SimConfig`),
//! [`env`] (`CarEnv`, the `dropj_env::Env` implementation, metrics, snapshots), [`driver`]
//! (scripted human-like driver), [`mix`] (the driver mix of `collect --driver mix`),
//! [`coverage`] (coverage figures of recordings), [`record`] (protocol messages), [`collect`] (MCAP recordings),
//! [`lockstep`] (the request handling of the lockstep service, without the bus), [`setup`] (what
//! the CLI's arguments mean: the env and config files, the collection plan, the argument checks).
//! This library never opens a Zenoh session; the binary's bus code does.

pub mod car;
pub mod collect;
pub mod config;
pub mod coverage;
pub mod driver;
pub mod env;
pub mod keyboard;
pub mod lockstep;
pub mod mix;
pub mod play;
pub mod record;
pub mod render;
pub mod setup;
pub mod track;

pub use config::{Assists, EnvKind, SimConfig};
pub use env::{CarEnv, EpisodeMetrics, Snapshot, StepInfo};
