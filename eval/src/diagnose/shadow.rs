//! [`Shadow`]: the in-process copy of the episode's simulator, stepped beside the bus
//! simulator and checked against it step by step ([`ShadowedEnv`]).

use std::sync::{Arc, Mutex};

use dropj_env::Env;
use dropj_protocol::msg::CarAction;
use dropj_simulator::{CarEnv, SimConfig, Snapshot};

use crate::runner::{EnvClient, EvalError, ResetOut, StepOut};

use super::*;

/// The in-process copy of the episode's simulator, stepped beside the bus simulator.
pub struct Shadow {
    env: CarEnv,
    frame: Vec<u8>,
    live: bool,
    in_sync: bool,
    /// Steps (and resets) compared with the bus simulator, in total.
    pub compared: u64,
    /// Of them, those whose reward, off-road flag, end or observation differed.
    pub mismatches: u64,
}

/// A [`Shadow`] shared by the env wrapper and the policy that reads it.
pub type SharedShadow = Arc<Mutex<Shadow>>;

pub(crate) fn lock(s: &SharedShadow) -> std::sync::MutexGuard<'_, Shadow> {
    s.lock().unwrap_or_else(std::sync::PoisonError::into_inner)
}

impl Shadow {
    /// A shadow simulator of `cfg` (the same as the bus simulator's).
    pub fn new(cfg: SimConfig) -> Shadow {
        Shadow {
            env: CarEnv::new(cfg),
            frame: Vec::new(),
            live: false,
            in_sync: false,
            compared: 0,
            mismatches: 0,
        }
    }

    /// Shared.
    pub fn shared(cfg: SimConfig) -> SharedShadow {
        Arc::new(Mutex::new(Shadow::new(cfg)))
    }

    /// The config.
    pub fn config(&self) -> &SimConfig {
        self.env.config()
    }

    /// The current observation (rgb8).
    pub fn frame(&self) -> &[u8] {
        &self.frame
    }

    /// A snapshot of the current state (`None` before the first reset).
    pub fn snapshot(&self) -> Option<Snapshot> {
        self.env.snapshot()
    }

    /// True while every step of this episode matched the bus simulator.
    pub fn in_sync(&self) -> bool {
        self.live && self.in_sync
    }

    fn mismatch(&mut self, what: &str) {
        self.mismatches += 1;
        if self.in_sync {
            tracing::warn!(
                "the in-process simulator differs from the bus simulator ({what}); the diagnostics of this episode stop (is the bus simulator started with another config?)"
            );
        }
        self.in_sync = false;
    }

    fn reset(&mut self, seed: u64, bus_obs: &[u8]) -> Result<(), EvalError> {
        let (frame, _) = self.env.reset(Some(seed)).map_err(env_err)?;
        self.frame = frame.data;
        self.live = true;
        self.in_sync = true;
        self.compared += 1;
        if self.frame != bus_obs {
            self.mismatch("reset observation");
        }
        Ok(())
    }

    fn step(&mut self, a: &CarAction, bus: &StepOut) {
        if !self.live {
            return;
        }
        self.compared += 1;
        match self.env.step(a) {
            Ok(s) => {
                let done = s.end.is_some();
                self.frame = s.obs.data;
                if s.reward != bus.reward || s.info.crash != bus.crash || done != bus.done {
                    self.mismatch("reward, off-road flag or end");
                } else if self.frame != bus.obs.data {
                    self.mismatch("observation");
                }
                if done {
                    self.live = false;
                }
            }
            Err(e) => {
                self.mismatch(&e.to_string());
                self.live = false;
            }
        }
    }
}

/// An [`EnvClient`] that steps a [`Shadow`] beside the real one and compares them.
pub struct ShadowedEnv<'a> {
    inner: &'a mut dyn EnvClient,
    shadow: SharedShadow,
}

impl<'a> ShadowedEnv<'a> {
    /// `inner` with `shadow` beside it.
    pub fn new(inner: &'a mut dyn EnvClient, shadow: SharedShadow) -> ShadowedEnv<'a> {
        ShadowedEnv { inner, shadow }
    }
}

impl EnvClient for ShadowedEnv<'_> {
    fn reset(&mut self, seed: u64) -> Result<ResetOut, EvalError> {
        let r = self.inner.reset(seed)?;
        lock(&self.shadow).reset(seed, &r.obs.data)?;
        Ok(r)
    }
    fn step(&mut self, action: &CarAction) -> Result<StepOut, EvalError> {
        let s = self.inner.step(action)?;
        lock(&self.shadow).step(action, &s);
        Ok(s)
    }
}
