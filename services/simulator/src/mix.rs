//! The driver mix of `collect --driver mix`: the scripted driver of [`crate::driver`] with
//! seeded behaviours layered on top, so that the recordings show what the MPC's candidate
//! action sequences do (hard steering held for 5–25 steps, braking bursts, gas-off coasting,
//! weaving, partial throttle) and what grass looks like: excursions that leave the road, stay
//! on the grass for a while and come back. Each episode draws its own style (speeds, how often
//! behaviours start, keyboard-like or analogue-like inputs). Deterministic: the same episode
//! seed and env give the same actions. Like the scripted driver it reads the env only through
//! `CarEnv`'s public accessors.

use crate::driver::{DriverConfig, ScriptedDriver};
use crate::env::CarEnv;
use dropj_protocol::msg::CarAction;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};

/// Tunables of the driver mix.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct MixConfig {
    /// Behaviours started per simulated minute while following the road (on average; each
    /// episode scales it by a style factor in [0.6, 1.4]).
    pub behaviours_per_min: f32,
    /// Relative weights of the behaviours: hard steer held, braking burst, coasting, weaving,
    /// excursion onto the grass.
    pub weights: [f32; 5],
    /// Shortest and longest hold of a hard steer, steps.
    pub hold_steps: [u32; 2],
    /// Shortest and longest stay on the grass during an excursion, steps.
    pub grass_steps: [u32; 2],
    /// Share of episodes driven with analogue-like inputs (smoothed steering, partial gas and
    /// brake) instead of keyboard-like −1/0/+1, 0/1, 0/0.8.
    pub analogue_share: f32,
    /// Probability per step of a random key mistake of the underlying scripted driver.
    pub key_noise: f32,
}

impl Default for MixConfig {
    fn default() -> Self {
        MixConfig {
            behaviours_per_min: 32.0,
            weights: [0.3, 0.15, 0.15, 0.1, 0.3],
            hold_steps: [5, 25],
            grass_steps: [5, 40],
            analogue_share: 0.5,
            key_noise: 0.03,
        }
    }
}

/// What the mix is doing on top of the scripted driver.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Behaviour {
    /// The scripted driver alone.
    Follow,
    /// Hard steer `steer` (±1) with constant `gas`/`brake`, for `left` more steps.
    Hold {
        steer: f32,
        gas: f32,
        brake: f32,
        left: u32,
    },
    /// Braking with `brake`, the scripted driver steering.
    Brake { brake: f32, left: u32 },
    /// No gas, the scripted driver steering.
    Coast { left: u32 },
    /// Full steer alternating sign every `period` steps.
    Weave {
        sign: f32,
        period: u32,
        phase: u32,
        gas: f32,
        left: u32,
    },
    /// Steering `side` until no wheel is on the road (at most `left` steps).
    Leave { side: f32, gas: f32, left: u32 },
    /// On the grass: mild steering `steer`, `gas`, for `left` more steps.
    Grass { steer: f32, gas: f32, left: u32 },
    /// Back to the road at a low speed; ends after `settle` steps with all wheels on a tile
    /// or when `left` runs out.
    Recover { settle: u32, left: u32 },
}

/// Per-episode style.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Style {
    rate_factor: f32,
    analogue: bool,
    /// Smoothing factor of analogue inputs (fraction of the way to the key value per step).
    alpha: f32,
    /// Largest gas of analogue inputs.
    gas_max: f32,
    /// Brake of analogue inputs when the scripted driver brakes.
    brake_level: f32,
}

/// The driver mix.
#[derive(Debug, Clone)]
pub struct MixDriver {
    cfg: MixConfig,
    rng: ChaCha8Rng,
    base: ScriptedDriver,
    style: Style,
    behaviour: Behaviour,
    steer_s: f32,
    gas_s: f32,
}

impl MixDriver {
    /// A mix driver for the episode with this seed (call [`MixDriver::reset`] for the next).
    pub fn new(cfg: MixConfig, episode_seed: u64) -> Self {
        let mut d = MixDriver {
            cfg,
            rng: ChaCha8Rng::seed_from_u64(0),
            base: ScriptedDriver::new(DriverConfig::default(), 0),
            style: Style {
                rate_factor: 1.0,
                analogue: false,
                alpha: 1.0,
                gas_max: 1.0,
                brake_level: 0.8,
            },
            behaviour: Behaviour::Follow,
            steer_s: 0.0,
            gas_s: 0.0,
        };
        d.reset(episode_seed);
        d
    }

    /// Starts the episode with this seed: a fresh random stream and a fresh style.
    pub fn reset(&mut self, episode_seed: u64) {
        self.rng = ChaCha8Rng::seed_from_u64(episode_seed ^ 0x4D49_5844_5249_5645);
        let r = &mut self.rng;
        let min_speed = r.random_range(12.0..=22.0);
        let max_speed = r.random_range(30.0..=50.0);
        let base_cfg = DriverConfig {
            excursions_per_min: 0.0,
            min_speed,
            max_speed,
            max_offset: r.random_range(1.0..=4.0),
            key_noise: self.cfg.key_noise,
            ..DriverConfig::default()
        };
        self.style = Style {
            rate_factor: r.random_range(0.6..=1.4),
            analogue: r.random::<f32>() < self.cfg.analogue_share,
            alpha: r.random_range(0.15..=0.5),
            gas_max: r.random_range(0.3..=1.0),
            brake_level: r.random_range(0.2..=0.8),
        };
        let base_seed = r.random::<u64>();
        self.base = ScriptedDriver::new(base_cfg, base_seed);
        self.behaviour = Behaviour::Follow;
        self.steer_s = 0.0;
        self.gas_s = 0.0;
    }

    /// True while an excursion (leaving, on the grass, recovering) is under way.
    pub fn in_excursion(&self) -> bool {
        matches!(
            self.behaviour,
            Behaviour::Leave { .. } | Behaviour::Grass { .. } | Behaviour::Recover { .. }
        )
    }

    /// Name of the current behaviour (for logs and tests).
    pub fn behaviour_name(&self) -> &'static str {
        match self.behaviour {
            Behaviour::Follow => "follow",
            Behaviour::Hold { .. } => "hold",
            Behaviour::Brake { .. } => "brake",
            Behaviour::Coast { .. } => "coast",
            Behaviour::Weave { .. } => "weave",
            Behaviour::Leave { .. } => "leave",
            Behaviour::Grass { .. } => "grass",
            Behaviour::Recover { .. } => "recover",
        }
    }

    /// The next action for the env's current state.
    pub fn act(&mut self, env: &CarEnv) -> CarAction {
        // The scripted driver runs every step so that its slowly varying intentions move on.
        let key = self.base.act(env);
        let speed = env.car_states().first().map(|h| h.speed()).unwrap_or(0.0);
        let on_road = env.wheels_on_road();
        let dt_min = env.config().dt_secs / 60.0;
        self.behaviour = self.next_behaviour(on_road, dt_min);
        let follow = self.follow(key);
        match self.behaviour {
            Behaviour::Follow => follow,
            Behaviour::Hold {
                steer, gas, brake, ..
            } => CarAction { steer, gas, brake },
            Behaviour::Brake { brake, .. } => CarAction {
                steer: follow.steer,
                gas: 0.0,
                brake,
            },
            Behaviour::Coast { .. } => CarAction {
                steer: follow.steer,
                gas: 0.0,
                brake: 0.0,
            },
            Behaviour::Weave { sign, gas, .. } => CarAction {
                steer: sign,
                gas,
                brake: 0.0,
            },
            Behaviour::Leave { side, gas, .. } => CarAction {
                steer: side,
                gas: if speed > 32.0 { 0.0 } else { gas },
                brake: 0.0,
            },
            Behaviour::Grass { steer, gas, .. } => CarAction {
                steer,
                gas: if speed > 28.0 { 0.0 } else { gas },
                brake: 0.0,
            },
            Behaviour::Recover { .. } => CarAction {
                steer: follow.steer,
                gas: if speed > 20.0 {
                    0.0
                } else {
                    follow.gas.max(0.3)
                },
                brake: if speed > 30.0 { 0.4 } else { 0.0 },
            },
        }
    }

    /// The scripted driver's keys, smoothed and scaled in analogue episodes.
    fn follow(&mut self, key: CarAction) -> CarAction {
        if !self.style.analogue {
            self.steer_s = key.steer;
            self.gas_s = key.gas;
            return key;
        }
        let a = self.style.alpha;
        self.steer_s += (key.steer - self.steer_s) * a;
        self.gas_s += (key.gas * self.style.gas_max - self.gas_s) * a;
        let q = |v: f32| (v * 100.0).round() / 100.0;
        CarAction {
            steer: q(self.steer_s.clamp(-1.0, 1.0)),
            gas: q(self.gas_s.clamp(0.0, 1.0)),
            brake: if key.brake > 0.0 {
                self.style.brake_level
            } else {
                0.0
            },
        }
    }

    fn side(&mut self) -> f32 {
        if self.rng.random::<bool>() { 1.0 } else { -1.0 }
    }

    /// A gas level for a held action: mostly the MPC's small magnitudes, sometimes none or full.
    fn held_gas(&mut self) -> f32 {
        match self.rng.random_range(0..6) {
            0 => 0.0,
            1 | 2 => 0.1,
            3 | 4 => 0.2,
            _ => self.rng.random_range(0.3..=1.0),
        }
    }

    fn start_behaviour(&mut self) -> Behaviour {
        let w = self.cfg.weights;
        let total: f32 = w.iter().map(|x| x.max(0.0)).sum();
        if total <= 0.0 {
            return Behaviour::Follow;
        }
        let mut pick = self.rng.random::<f32>() * total;
        let mut which = w.len() - 1;
        for (i, x) in w.iter().enumerate() {
            if pick < x.max(0.0) {
                which = i;
                break;
            }
            pick -= x.max(0.0);
        }
        let [h0, h1] = self.cfg.hold_steps;
        match which {
            0 => {
                let steer = self.side();
                let gas = self.held_gas();
                let brake = if self.rng.random::<f32>() < 0.2 {
                    self.rng.random_range(0.05..=0.3)
                } else {
                    0.0
                };
                let left = self.rng.random_range(h0.min(h1)..=h1.max(h0));
                Behaviour::Hold {
                    steer,
                    gas: if brake > 0.0 { gas.min(0.1) } else { gas },
                    brake,
                    left,
                }
            }
            1 => Behaviour::Brake {
                brake: [0.05, 0.1, 0.2, 0.2, 0.5, 0.8][self.rng.random_range(0..6)],
                left: self.rng.random_range(5..=20),
            },
            2 => Behaviour::Coast {
                left: self.rng.random_range(10..=40),
            },
            3 => {
                let sign = self.side();
                let gas = self.held_gas();
                Behaviour::Weave {
                    sign,
                    period: self.rng.random_range(4..=12),
                    phase: 0,
                    gas,
                    left: self.rng.random_range(20..=60),
                }
            }
            _ => {
                let side = self.side();
                let gas = self.held_gas().max(0.1);
                Behaviour::Leave {
                    side,
                    gas,
                    left: 40,
                }
            }
        }
    }

    fn next_behaviour(&mut self, on_road: u32, dt_min: f32) -> Behaviour {
        let [g0, g1] = self.cfg.grass_steps;
        match self.behaviour {
            Behaviour::Follow => {
                let p = self.cfg.behaviours_per_min * self.style.rate_factor * dt_min;
                if self.rng.random::<f32>() < p {
                    self.start_behaviour()
                } else {
                    Behaviour::Follow
                }
            }
            Behaviour::Hold {
                steer,
                gas,
                brake,
                left,
            } => {
                if left <= 1 {
                    self.after(on_road)
                } else {
                    Behaviour::Hold {
                        steer,
                        gas,
                        brake,
                        left: left - 1,
                    }
                }
            }
            Behaviour::Brake { brake, left } => {
                if left <= 1 {
                    self.after(on_road)
                } else {
                    Behaviour::Brake {
                        brake,
                        left: left - 1,
                    }
                }
            }
            Behaviour::Coast { left } => {
                if left <= 1 {
                    self.after(on_road)
                } else {
                    Behaviour::Coast { left: left - 1 }
                }
            }
            Behaviour::Weave {
                sign,
                period,
                phase,
                gas,
                left,
            } => {
                if left <= 1 {
                    self.after(on_road)
                } else {
                    let (sign, phase) = if phase + 1 >= period {
                        (-sign, 0)
                    } else {
                        (sign, phase + 1)
                    };
                    Behaviour::Weave {
                        sign,
                        period,
                        phase,
                        gas,
                        left: left - 1,
                    }
                }
            }
            Behaviour::Leave { side, gas, left } => {
                if on_road == 0 || left <= 1 {
                    let steer = if self.rng.random::<f32>() < 0.5 {
                        0.0
                    } else {
                        side * self.rng.random_range(0.1..=0.6)
                    };
                    let gas = self.held_gas().max(0.1);
                    Behaviour::Grass {
                        steer,
                        gas,
                        left: self.rng.random_range(g0.min(g1)..=g1.max(g0)),
                    }
                } else {
                    Behaviour::Leave {
                        side,
                        gas,
                        left: left - 1,
                    }
                }
            }
            Behaviour::Grass { steer, gas, left } => {
                if left <= 1 {
                    Behaviour::Recover {
                        settle: 0,
                        left: 200,
                    }
                } else {
                    Behaviour::Grass {
                        steer,
                        gas,
                        left: left - 1,
                    }
                }
            }
            Behaviour::Recover { settle, left } => {
                let settle = if on_road == 4 { settle + 1 } else { 0 };
                if settle >= 10 || left <= 1 {
                    Behaviour::Follow
                } else {
                    Behaviour::Recover {
                        settle,
                        left: left - 1,
                    }
                }
            }
        }
    }

    /// After a behaviour: back to following, through a recovery when it left the road.
    fn after(&self, on_road: u32) -> Behaviour {
        if on_road < 4 {
            Behaviour::Recover {
                settle: 0,
                left: 200,
            }
        } else {
            Behaviour::Follow
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{EnvKind, SimConfig};
    use dropj_env::Env;

    fn drive(seed: u64, steps: usize) -> (Vec<CarAction>, u32, crate::EpisodeMetrics) {
        let mut env = CarEnv::new(SimConfig {
            render_obs: false,
            ..SimConfig::for_kind(EnvKind::Cr)
        });
        env.reset(Some(seed)).expect("reset");
        let mut d = MixDriver::new(MixConfig::default(), seed);
        let mut actions = Vec::new();
        let mut off = 0;
        for _ in 0..steps {
            let a = d.act(&env);
            actions.push(a);
            let s = env.step(&a).expect("step");
            off += s.info.off_road as u32;
            if s.done() {
                break;
            }
        }
        (actions, off, env.metrics())
    }

    #[test]
    fn same_seed_same_actions_other_seed_other_actions() {
        let (a, _, _) = drive(5, 300);
        let (b, _, _) = drive(5, 300);
        let (c, _, _) = drive(6, 300);
        assert_eq!(a, b);
        assert_ne!(a, c);
    }

    #[test]
    fn the_mix_leaves_the_road_holds_hard_steer_and_brakes_and_comes_back() {
        let (mut off, mut steps, mut long_holds, mut brakes, mut tiles) = (0, 0, 0, 0, 0);
        for seed in 0..2 {
            let (actions, o, m) = drive(seed, 1000);
            off += o;
            steps += actions.len();
            tiles += m.tiles_visited;
            brakes += actions.iter().filter(|a| a.brake > 0.0).count();
            let mut run = 0;
            for a in &actions {
                if a.steer.abs() >= 0.9 {
                    run += 1;
                } else {
                    long_holds += (run >= 10) as u32;
                    run = 0;
                }
            }
        }
        let share = off as f32 / steps as f32;
        assert!(share > 0.08 && share < 0.45, "off-road share {share}");
        assert!(
            long_holds >= 4,
            "runs of hard steer ≥ 10 steps: {long_holds}"
        );
        assert!(brakes > 20, "braking steps: {brakes}");
        assert!(tiles > 80, "it recovers and keeps going: {tiles} tiles");
    }
}
