//! The simulator service's domain logic, without the bus: [`Lockstep`] answers `SimReset` /
//! `SimStep` requests for several envs of one process; [`Realtime`] is the 50 Hz loop body that
//! holds the latest action and produces the obs/telemetry/episode messages of each tick.
//! Bad requests (unknown env, NaN or out-of-range actions, a step before reset) are rejected
//! with an error and counted, never applied. The binary's `serve.rs` wires these to Zenoh.

use crate::config::SimConfig;
use crate::env::CarEnv;
use crate::record::{self, SimClock};
use dropj_env::{Env, EnvError, validate_action};
use dropj_protocol::msg::sim::{SimReset, SimResetReply, SimStep, SimStepReply};
use dropj_protocol::msg::{CarAction, CarTelemetry, EpisodeEvent, Image};
use std::sync::atomic::{AtomicU64, Ordering};

/// Why a request was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum RequestError {
    /// No env with that index in this process.
    #[error("no env {index} (this simulator has {count})")]
    NoSuchEnv {
        /// Requested index.
        index: u32,
        /// Envs in the process.
        count: usize,
    },
    /// The env refused (invalid action, needs reset, setup failure).
    #[error(transparent)]
    Env(#[from] EnvError),
}

/// Counters of refused requests.
#[derive(Debug, Default)]
pub struct Rejections {
    /// Actions with NaN/inf or out-of-range values.
    pub invalid_actions: AtomicU64,
    /// Other refused requests (bad index, step before reset).
    pub other: AtomicU64,
}

impl Rejections {
    fn count(&self, e: &RequestError) {
        let c = match e {
            RequestError::Env(EnvError::InvalidAction(_)) => &self.invalid_actions,
            _ => &self.other,
        };
        c.fetch_add(1, Ordering::Relaxed);
    }
    /// Total refused requests.
    pub fn total(&self) -> u64 {
        self.invalid_actions.load(Ordering::Relaxed) + self.other.load(Ordering::Relaxed)
    }
}

struct Slot {
    env: CarEnv,
    clock: SimClock,
}

/// Several envs answering lockstep requests.
pub struct Lockstep {
    slots: Vec<Slot>,
    /// Refused requests.
    pub rejections: Rejections,
}

impl Lockstep {
    /// `n_envs` envs of the same configuration.
    pub fn new(cfg: &SimConfig, n_envs: usize) -> Lockstep {
        let slots = (0..n_envs.max(1))
            .map(|_| Slot {
                env: CarEnv::new(cfg.clone()),
                clock: SimClock::new(cfg.dt_secs),
            })
            .collect();
        Lockstep {
            slots,
            rejections: Rejections::default(),
        }
    }

    /// Number of envs.
    pub fn len(&self) -> usize {
        self.slots.len()
    }

    /// Always false (there is at least one env).
    pub fn is_empty(&self) -> bool {
        self.slots.is_empty()
    }

    fn slot(&mut self, index: u32) -> Result<&mut Slot, RequestError> {
        let count = self.slots.len();
        self.slots
            .get_mut(index as usize)
            .ok_or(RequestError::NoSuchEnv { index, count })
    }

    /// Handles a `SimReset`.
    pub fn reset(&mut self, req: &SimReset) -> Result<SimResetReply, RequestError> {
        let res = self.do_reset(req);
        self.counted(res)
    }

    /// Counts a refused request (by kind) and passes the result on.
    fn counted<T>(&self, res: Result<T, RequestError>) -> Result<T, RequestError> {
        if let Err(e) = &res {
            self.rejections.count(e);
        }
        res
    }

    fn do_reset(&mut self, req: &SimReset) -> Result<SimResetReply, RequestError> {
        let i = req.env_index;
        let slot = self.slot(i)?;
        let (obs, info) = slot.env.reset(req.has_seed.then_some(req.seed))?;
        let t = slot.clock.tick();
        Ok(SimResetReply {
            env_index: i,
            seed: slot.env.seed().unwrap_or_default(),
            env_id: slot.env.config().kind.env_id().to_string(),
            obs: record::image(&obs, t, i),
            telemetry: record::telemetry(&info, 0.0, CarAction::default(), t, i),
        })
    }

    /// Handles a `SimStep`.
    pub fn step(&mut self, req: &SimStep) -> Result<SimStepReply, RequestError> {
        let res = self.do_step(req);
        self.counted(res)
    }

    fn do_step(&mut self, req: &SimStep) -> Result<SimStepReply, RequestError> {
        let i = req.env_index;
        validate_action(&req.action)?;
        let slot = self.slot(i)?;
        let step = slot.env.step(&req.action)?;
        let t = slot.clock.tick();
        let kind = slot.env.config().kind;
        let seed = slot.env.seed().unwrap_or_default();
        let m = slot.env.metrics();
        let mut episode = record::episode_end(kind, seed, &m, step.end, t, i);
        if step.end.is_none() {
            episode.kind = dropj_protocol::msg::EpisodeEventKind::Start as u8;
            episode.end_reason.clear();
        }
        Ok(SimStepReply {
            env_index: i,
            reward: step.reward,
            terminated: step.terminated(),
            truncated: step.truncated(),
            end_reason: if step.end.is_some() {
                record::end_reason_str(step.end).to_string()
            } else {
                String::new()
            },
            succ: step.info.succ,
            crash: step.info.crash,
            chuck: step.info.chuck,
            car: step.info.car,
            obs: record::image(&step.obs, t, i),
            telemetry: record::telemetry(&step.info, step.reward, req.action, t, i),
            episode,
        })
    }
}

/// What one real-time tick publishes.
#[derive(Debug, Clone, Default)]
pub struct TickOutput {
    /// Episode events (an END and the next START when an episode ended; a START at the first tick).
    pub events: Vec<EpisodeEvent>,
    /// The observation.
    pub obs: Option<Image>,
    /// The telemetry.
    pub telemetry: Option<CarTelemetry>,
}

/// The real-time loop body of one env: holds the latest valid action, steps at each tick,
/// resets automatically when an episode ends (next seed of the stream).
pub struct Realtime {
    env: CarEnv,
    clock: SimClock,
    action: CarAction,
    started: bool,
    /// Refused actions.
    pub rejections: Rejections,
}

impl Realtime {
    /// A real-time env; episodes start at `seed`, then follow the seed stream.
    pub fn new(cfg: &SimConfig) -> Realtime {
        Realtime {
            env: CarEnv::new(cfg.clone()),
            clock: SimClock::new(cfg.dt_secs),
            action: CarAction::default(),
            started: false,
            rejections: Rejections::default(),
        }
    }

    /// Sets the action held from the next tick on; invalid actions are refused and counted.
    pub fn set_action(&mut self, a: CarAction) -> Result<(), EnvError> {
        if let Err(e) = validate_action(&a) {
            self.rejections
                .invalid_actions
                .fetch_add(1, Ordering::Relaxed);
            return Err(e);
        }
        self.action = a;
        Ok(())
    }

    /// The env (for the large view).
    pub fn env(&self) -> &CarEnv {
        &self.env
    }

    /// Starts an episode now (first tick or a restart request).
    pub fn restart(&mut self, seed: Option<u64>) -> Result<TickOutput, EnvError> {
        let mut out = TickOutput::default();
        if self.started {
            let m = self.env.metrics();
            let kind = self.env.config().kind;
            out.events.push(record::episode_end(
                kind,
                self.env.seed().unwrap_or_default(),
                &m,
                None,
                self.clock.now_ns(),
                0,
            ));
        }
        let (obs, info) = self.env.reset(seed)?;
        self.started = true;
        self.action = CarAction::default();
        let t = self.clock.tick();
        out.events.push(record::episode_start(
            self.env.config().kind,
            self.env.seed().unwrap_or_default(),
            t,
            0,
        ));
        out.obs = Some(record::image(&obs, t, 0));
        out.telemetry = Some(record::telemetry(&info, 0.0, CarAction::default(), t, 0));
        Ok(out)
    }

    /// One 20 ms tick: step with the held action (or start the first episode).
    pub fn tick(&mut self, first_seed: u64) -> Result<TickOutput, EnvError> {
        if !self.started {
            return self.restart(Some(first_seed));
        }
        let a = self.action;
        let step = self.env.step(&a)?;
        let t = self.clock.tick();
        let mut out = TickOutput {
            events: Vec::new(),
            obs: Some(record::image(&step.obs, t, 0)),
            telemetry: Some(record::telemetry(&step.info, step.reward, a, t, 0)),
        };
        if step.done() {
            let m = self.env.metrics();
            let kind = self.env.config().kind;
            out.events.push(record::episode_end(
                kind,
                self.env.seed().unwrap_or_default(),
                &m,
                step.end,
                t,
                0,
            ));
            self.started = false;
            let next = self.restart(None)?;
            out.events.extend(next.events);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::EnvKind;

    #[test]
    fn lockstep_serves_several_envs_and_rejects_bad_requests() {
        let mut ls = Lockstep::new(&SimConfig::for_kind(EnvKind::Cr), 2);
        assert!(matches!(
            ls.step(&SimStep {
                env_index: 0,
                action: CarAction::default()
            }),
            Err(RequestError::Env(EnvError::NeedsReset(_)))
        ));
        let r0 = ls
            .reset(&SimReset {
                env_index: 0,
                has_seed: true,
                seed: 5,
            })
            .expect("reset");
        let r1 = ls
            .reset(&SimReset {
                env_index: 1,
                has_seed: true,
                seed: 6,
            })
            .expect("reset");
        assert_eq!((r0.seed, r1.seed), (5, 6));
        assert_eq!(
            (r0.obs.width, r0.obs.height, r0.obs.encoding.as_str()),
            (84, 84, "rgb8")
        );
        assert_eq!(r0.obs.header.frame_id, "env0");
        assert_eq!(r1.telemetry.env_index, 1);
        let s = ls
            .step(&SimStep {
                env_index: 1,
                action: CarAction {
                    steer: 0.0,
                    gas: 1.0,
                    brake: 0.0,
                },
            })
            .expect("step");
        assert_eq!(s.telemetry.step, 1);
        assert_eq!(s.obs.header.stamp, s.telemetry.header.stamp);
        assert!(s.end_reason.is_empty());
        let nan = SimStep {
            env_index: 0,
            action: CarAction {
                steer: f32::NAN,
                gas: 0.0,
                brake: 0.0,
            },
        };
        assert!(ls.step(&nan).is_err());
        assert!(
            ls.step(&SimStep {
                env_index: 0,
                action: CarAction {
                    steer: 0.0,
                    gas: 9.0,
                    brake: 0.0
                }
            })
            .is_err()
        );
        assert!(matches!(
            ls.step(&SimStep {
                env_index: 7,
                action: CarAction::default()
            }),
            Err(RequestError::NoSuchEnv { .. })
        ));
        assert_eq!(ls.rejections.invalid_actions.load(Ordering::Relaxed), 2);
        assert_eq!(ls.rejections.total(), 4);
    }

    #[test]
    fn realtime_holds_the_action_and_restarts_episodes() {
        let cfg = SimConfig {
            max_episode_steps: 5,
            ..SimConfig::for_kind(EnvKind::Cr)
        };
        let mut rt = Realtime::new(&cfg);
        let first = rt.tick(1).expect("tick");
        assert_eq!(first.events.len(), 1);
        rt.set_action(CarAction {
            steer: 0.0,
            gas: 1.0,
            brake: 0.0,
        })
        .expect("valid");
        assert!(
            rt.set_action(CarAction {
                steer: f32::NAN,
                gas: 1.0,
                brake: 0.0
            })
            .is_err()
        );
        let mut ends = 0;
        for _ in 0..5 {
            let out = rt.tick(1).expect("tick");
            assert_eq!(
                out.telemetry.as_ref().map(|t| t.action.gas),
                Some(1.0),
                "the valid action is held"
            );
            ends += out.events.iter().filter(|e| e.kind == 1).count();
        }
        assert_eq!(ends, 1);
        assert_eq!(rt.rejections.invalid_actions.load(Ordering::Relaxed), 1);
    }
}
