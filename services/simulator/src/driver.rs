//! A scripted, human-like driver for headless "real-world" data: it follows the track with a
//! look-ahead controller, drifts laterally, varies its target speed, presses keys like a person
//! (steer −1/0/+1, gas 0/1, brake 0/0.8 — the action set of the keyboard recordings), and at a
//! configurable rate makes deliberate excursions onto the grass followed by recoveries (the
//! paper asks the data to contain failures). In the obstacle envs it sometimes aims at a
//! chuckhole or a scripted car ahead. Seeded: same seed and env → same actions.
//! It reads the env's state only through `CarEnv`'s public accessors.

use crate::env::CarEnv;
use dropj_protocol::msg::CarAction;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};

/// Tunables of the scripted driver.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct DriverConfig {
    /// Grass excursions started per simulated minute (on average).
    pub excursions_per_min: f32,
    /// Steps an excursion steers away from the road before recovering.
    pub excursion_steps: u32,
    /// Obstacle touches attempted per simulated minute (OCR only).
    pub obstacle_touches_per_min: f32,
    /// Lowest target speed, units/s.
    pub min_speed: f32,
    /// Highest target speed, units/s.
    pub max_speed: f32,
    /// Largest lateral drift from the centre line, world units.
    pub max_offset: f32,
    /// Probability per step of a random key mistake.
    pub key_noise: f32,
}

impl Default for DriverConfig {
    fn default() -> Self {
        DriverConfig {
            excursions_per_min: 3.0,
            excursion_steps: 15,
            obstacle_touches_per_min: 4.0,
            min_speed: 18.0,
            max_speed: 45.0,
            max_offset: 3.0,
            key_noise: 0.03,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
enum Mode {
    Follow,
    /// Steering away to one side for `left` more steps.
    Excursion {
        side: f32,
        left: u32,
    },
    /// Slow, careful driving back to the road.
    Recover {
        left: u32,
    },
    /// Aiming at a world point (an obstacle) for `left` steps.
    Aim {
        x: f32,
        y: f32,
        left: u32,
    },
}

/// The driver.
#[derive(Debug, Clone)]
pub struct ScriptedDriver {
    cfg: DriverConfig,
    rng: ChaCha8Rng,
    mode: Mode,
    target_speed: f32,
    offset: f32,
    offset_goal: f32,
}

impl ScriptedDriver {
    /// A driver with its own seed.
    pub fn new(cfg: DriverConfig, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let target_speed = rng.random_range(cfg.min_speed..=cfg.max_speed);
        ScriptedDriver {
            cfg,
            rng,
            mode: Mode::Follow,
            target_speed,
            offset: 0.0,
            offset_goal: 0.0,
        }
    }

    /// True while an excursion or its recovery is under way.
    pub fn in_excursion(&self) -> bool {
        matches!(self.mode, Mode::Excursion { .. } | Mode::Recover { .. })
    }

    /// Starts a new episode (keeps the random stream).
    pub fn reset(&mut self) {
        self.mode = Mode::Follow;
        self.offset = 0.0;
        self.offset_goal = 0.0;
    }

    /// The next action for the env's current state.
    pub fn act(&mut self, env: &CarEnv) -> CarAction {
        let (Some(track), Some(hs)) = (env.track(), env.car_states().first().copied()) else {
            return CarAction::default();
        };
        let dt_min = env.config().dt_secs / 60.0;
        let n = track.n_tiles();
        let (tile, _) = track.nearest_point(hs.x as f64, hs.y as f64);
        // Slowly varying intentions.
        if self.rng.random::<f32>() < 0.01 {
            self.target_speed = self
                .rng
                .random_range(self.cfg.min_speed..=self.cfg.max_speed);
        }
        if self.rng.random::<f32>() < 0.02 {
            self.offset_goal = self
                .rng
                .random_range(-self.cfg.max_offset..=self.cfg.max_offset);
        }
        self.offset += (self.offset_goal - self.offset) * 0.05;
        // Mode changes.
        self.mode = match self.mode {
            Mode::Follow => {
                if self.rng.random::<f32>() < self.cfg.excursions_per_min * dt_min {
                    let side = if self.rng.random::<bool>() { 1.0 } else { -1.0 };
                    Mode::Excursion {
                        side,
                        left: self.cfg.excursion_steps,
                    }
                } else if env.config().kind.is_obstacle()
                    && self.rng.random::<f32>() < self.cfg.obstacle_touches_per_min * dt_min
                {
                    self.pick_obstacle(env, hs.x, hs.y, hs.angle_rad)
                        .unwrap_or(Mode::Follow)
                } else {
                    Mode::Follow
                }
            }
            Mode::Excursion { side, left } => {
                if left == 0 {
                    Mode::Recover { left: 60 }
                } else {
                    Mode::Excursion {
                        side,
                        left: left - 1,
                    }
                }
            }
            Mode::Recover { left } => {
                if left == 0 {
                    Mode::Follow
                } else {
                    Mode::Recover { left: left - 1 }
                }
            }
            Mode::Aim { x, y, left } => {
                if left == 0 {
                    Mode::Follow
                } else {
                    Mode::Aim {
                        x,
                        y,
                        left: left - 1,
                    }
                }
            }
        };
        let speed = hs.speed();
        let lookahead = 3 + (speed / 10.0) as usize;
        let p = track.points[(tile + lookahead) % n];
        let (bs, bc) = (p.beta_rad.sin() as f32, p.beta_rad.cos() as f32);
        let (mut gx, mut gy) = (p.x as f32 + bc * self.offset, p.y as f32 + bs * self.offset);
        let mut target_speed = self.target_speed;
        // Curvature ahead: slow down for sharp turns like a person would.
        let far = track.points[(tile + lookahead + 8) % n];
        let turn = wrap(far.beta_rad as f32 - track.points[tile].beta_rad as f32).abs();
        target_speed = target_speed
            .min(60.0 - 70.0 * turn)
            .max(self.cfg.min_speed * 0.7);
        let mut steer_bias = 0.0;
        match self.mode {
            Mode::Excursion { side, .. } => {
                steer_bias = side;
                target_speed = target_speed.min(30.0);
            }
            Mode::Recover { .. } => target_speed = target_speed.min(22.0),
            Mode::Aim { x, y, .. } => {
                gx = x;
                gy = y;
                target_speed = target_speed.min(30.0);
            }
            Mode::Follow => {}
        }
        // Heading error to the goal: the car's forward is (−sin θ, cos θ).
        let desired = (gy - hs.y).atan2(gx - hs.x);
        let forward = hs.angle_rad + std::f32::consts::FRAC_PI_2;
        let err = wrap(desired - forward); // > 0: goal to the left
        if err.abs() > 1.2 {
            // Facing away from the road (after a spin or an excursion): turn around slowly.
            target_speed = target_speed.min(12.0);
        }
        let mut steer = if steer_bias != 0.0 {
            steer_bias
        } else if err > 0.05 {
            -1.0
        } else if err < -0.05 {
            1.0
        } else {
            0.0
        };
        let mut gas = if speed < target_speed { 1.0 } else { 0.0 };
        let mut brake = if speed > target_speed + 12.0 {
            0.8
        } else {
            0.0
        };
        if self.rng.random::<f32>() < self.cfg.key_noise {
            match self.rng.random_range(0..3) {
                0 => steer = [-1.0, 0.0, 1.0][self.rng.random_range(0..3)],
                1 => gas = 1.0 - gas,
                _ => brake = if brake > 0.0 { 0.0 } else { 0.8 },
            }
        }
        if brake > 0.0 {
            gas = 0.0;
        }
        CarAction { steer, gas, brake }
    }

    /// A chuckhole or NPC ahead of the car (within 40 units, in front) to drive into.
    fn pick_obstacle(&mut self, env: &CarEnv, x: f32, y: f32, angle: f32) -> Option<Mode> {
        let (fx, fy) = (-angle.sin(), angle.cos());
        let mut targets: Vec<[f32; 2]> = env.chuckholes().to_vec();
        targets.extend(env.car_states().iter().skip(1).map(|c| [c.x, c.y]));
        let ahead: Vec<[f32; 2]> = targets
            .into_iter()
            .filter(|t| {
                let (dx, dy) = (t[0] - x, t[1] - y);
                let along = dx * fx + dy * fy;
                along > 5.0 && dx.hypot(dy) < 40.0
            })
            .collect();
        if ahead.is_empty() {
            return None;
        }
        let t = ahead[self.rng.random_range(0..ahead.len())];
        Some(Mode::Aim {
            x: t[0],
            y: t[1],
            left: 60,
        })
    }
}

fn wrap(a: f32) -> f32 {
    let mut a = a % std::f32::consts::TAU;
    if a > std::f32::consts::PI {
        a -= std::f32::consts::TAU;
    } else if a < -std::f32::consts::PI {
        a += std::f32::consts::TAU;
    }
    a
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::{EnvKind, SimConfig};
    use dropj_env::Env;

    fn drive(
        kind: EnvKind,
        cfg: DriverConfig,
        seed: u64,
        steps: usize,
    ) -> (crate::EpisodeMetrics, u32) {
        let mut env = CarEnv::new(SimConfig {
            render_obs: false,
            ..SimConfig::for_kind(kind)
        });
        env.reset(Some(seed)).expect("reset");
        let mut d = ScriptedDriver::new(cfg, seed);
        let mut excursion_steps = 0;
        for _ in 0..steps {
            let a = d.act(&env);
            excursion_steps += d.in_excursion() as u32;
            if env.step(&a).expect("step").done() {
                break;
            }
        }
        (env.metrics(), excursion_steps)
    }

    #[test]
    fn follows_the_track_without_excursions() {
        let cfg = DriverConfig {
            excursions_per_min: 0.0,
            key_noise: 0.0,
            ..Default::default()
        };
        let (m, _) = drive(EnvKind::Cr, cfg, 1, 1000);
        assert!(m.tiles_visited > 110, "{m:?}");
        assert!(m.grass_rate() < 0.15, "{m:?}");
    }

    #[test]
    fn excursions_put_the_car_on_grass_and_it_comes_back() {
        let cfg = DriverConfig {
            excursions_per_min: 12.0,
            ..Default::default()
        };
        let (m, exc) = drive(EnvKind::Cr, cfg, 2, 1000);
        assert!(exc > 0);
        assert!(m.grass_rate() > 0.02, "{m:?}");
        assert!(m.tiles_visited > 100, "it recovers and keeps going: {m:?}");
    }

    #[test]
    fn obstacle_driver_touches_chuckholes_sometimes() {
        let cfg = DriverConfig {
            obstacle_touches_per_min: 30.0,
            excursions_per_min: 0.0,
            ..Default::default()
        };
        let mut touched = 0;
        for seed in 0..3 {
            touched += drive(EnvKind::OcrChuck, cfg.clone(), seed, 1000)
                .0
                .chuck_touched;
        }
        assert!(touched > 0);
    }
}
