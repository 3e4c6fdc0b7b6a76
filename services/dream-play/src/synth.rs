//! The synthetic player: drives a dream from its decoded frames alone (never simulator state:
//! a dream has none), keeps to the road by steering towards the road pixels ahead of the car,
//! and deliberately leaves it for the grass so that a configured fraction of its steps are
//! unsafe, as a person's dream play holds both safe and unsafe behaviour.
//!
//! The visits are a feedback on what it sees: it counts the steps with green under the car;
//! when the unsafe steps fall `burst_steps · rate` behind the target `rate · steps` it turns off
//! the road (to the side away from the road ahead, chosen by its seed when the road is
//! straight ahead) and stays off until the count has caught up, then steers back. Gas is held
//! in seeded blocks of 10 steps; with `brake_prob` > 0 (beyond the paper, off by default) a
//! block may brake instead, so that D holds braking, on the road and on the grass, which the
//! planner's braking candidates are scored on. Seeded and deterministic; [`play`] runs `batch`
//! episodes at once, unthrottled, one batched model call per step.

use dropj_protocol::msg::CarAction;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::PlayError;
use crate::record::next_episode;
use crate::session::{Live, Run};
use crate::vision::{View, look};

/// The synthetic player's settings (written into D's metadata).
#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct SynthConfig {
    /// Target fraction of steps with green under the car, 0..1.
    pub unsafe_rate: f64,
    /// Length, in unsafe steps, of the deficit that starts an excursion.
    pub burst_steps: u32,
    /// Probability that gas is held in a block of 10 steps.
    pub gas_prob: f64,
    /// Probability that a block of 10 steps brakes (no gas) instead; drawn before the gas.
    /// Absent in older D metadata, read as 0.
    #[serde(default)]
    pub brake_prob: f64,
    /// Brake strength of a braking block, 0..1.
    #[serde(default = "default_brake")]
    pub brake: f32,
    /// Steering dead band, as a fraction of the frame width.
    pub deadband: f32,
    /// Seed of the player's choices.
    pub seed: u64,
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig {
            unsafe_rate: 0.2,
            burst_steps: 20,
            gas_prob: 0.7,
            brake_prob: 0.0,
            brake: default_brake(),
            deadband: 0.03,
            seed: 0,
        }
    }
}

fn default_brake() -> f32 {
    0.5
}

/// What a block of 10 steps does with the pedals.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Pedal {
    Gas,
    Coast,
    Brake,
}

/// One synthetic player, for one episode.
pub struct SynthPlayer {
    cfg: SynthConfig,
    rng: ChaCha8Rng,
    steps: u64,
    unsafe_steps: u64,
    off_road: bool,
    side: f32,
    last_road: f32,
    pedal: Pedal,
    /// Steps since the excursion ended while still on grass (None: not returning).
    returning: Option<u32>,
    /// Running mean of how many unsafe steps a return to the road takes.
    return_steps: f64,
}

impl SynthPlayer {
    /// A player for episode `episode` (its seed is the config's seed and the episode).
    pub fn new(cfg: &SynthConfig, episode: u64) -> SynthPlayer {
        let mut rng =
            ChaCha8Rng::seed_from_u64(cfg.seed ^ episode.wrapping_mul(0xA076_1D64_78BD_642F));
        let side = if rng.random::<bool>() { 1.0 } else { -1.0 };
        SynthPlayer {
            cfg: cfg.clone(),
            rng,
            steps: 0,
            unsafe_steps: 0,
            off_road: false,
            side,
            last_road: -side,
            pedal: Pedal::Gas,
            returning: None,
            return_steps: 8.0,
        }
    }

    /// Steps seen and steps seen unsafe.
    pub fn counts(&self) -> (u64, u64) {
        (self.steps, self.unsafe_steps)
    }

    /// Takes note of a new frame (`unsafe_`: green under the car there).
    pub fn observe(&mut self, unsafe_: bool) {
        self.steps += 1;
        if unsafe_ {
            self.unsafe_steps += 1;
        }
        // How long the way back to the road took, learnt from each return.
        if let Some(k) = self.returning {
            if unsafe_ && k < 200 {
                self.returning = Some(k + 1);
            } else {
                self.return_steps = 0.7 * self.return_steps + 0.3 * f64::from(k);
                self.returning = None;
            }
        }
    }

    /// The action for the frame of `size`² just seen.
    pub fn act(&mut self, frame: &[u8], size: usize) -> CarAction {
        let view = look(frame, size);
        self.act_on(&view, size)
    }

    fn act_on(&mut self, view: &View, size: usize) -> CarAction {
        let rate = self.cfg.unsafe_rate.clamp(0.0, 1.0);
        // Unsafe steps still owed, counting the next one.
        let deficit = rate * (self.steps + 1) as f64 - self.unsafe_steps as f64;
        if !self.off_road && rate > 0.0 && deficit >= rate * f64::from(self.cfg.burst_steps) {
            self.off_road = true;
            if let Some(rx) = view.road_ahead_x {
                let d = view.car_x - rx;
                if d.abs() > self.cfg.deadband * size as f32 {
                    self.side = d.signum();
                }
            }
        } else if self.off_road && deficit <= 0.5 * self.return_steps * (1.0 - rate) {
            // Turn back while still owing the unsafe steps the way back will take anyway
            // (each of them pays off 1 − rate of the deficit), so the share does not overshoot.
            self.off_road = false;
            if view.is_unsafe() {
                self.returning = Some(0);
            }
        }
        if self.steps.is_multiple_of(10) {
            self.pedal =
                if self.cfg.brake_prob > 0.0 && self.rng.random::<f64>() < self.cfg.brake_prob {
                    Pedal::Brake
                } else if self.rng.random::<f64>() < self.cfg.gas_prob {
                    Pedal::Gas
                } else {
                    Pedal::Coast
                };
        }
        let band = self.cfg.deadband * size as f32;
        // Where the road is, relative to the car: seen ahead, else where it was seen last.
        let toward = match view.road_ahead_x {
            Some(rx) => {
                let d = rx - view.car_x;
                if d.abs() > band {
                    self.last_road = d.signum();
                }
                (d.abs() > band).then_some(d.signum())
            }
            None => Some(self.last_road),
        };
        let steer = if self.off_road {
            if !view.is_unsafe() {
                // Turn away only while the road still runs ahead of the car, then drive
                // straight off: turning on, the car would leave the road behind it and lose
                // sight of it.
                match view.road_ahead_x {
                    Some(rx) if (rx - view.car_x).abs() > 0.15 * size as f32 => 0.0,
                    _ => self.side,
                }
            } else {
                // On the grass: stay just off the road, never lose it from view.
                match view.road_ahead_x {
                    Some(rx) if (rx - view.car_x).abs() > 0.35 * size as f32 => {
                        (rx - view.car_x).signum()
                    }
                    Some(_) => 0.0,
                    None => self.last_road,
                }
            }
        } else {
            toward.unwrap_or(0.0)
        };
        CarAction {
            steer,
            gas: if self.pedal == Pedal::Gas { 1.0 } else { 0.0 },
            brake: if self.pedal == Pedal::Brake {
                self.cfg.brake.clamp(0.0, 1.0)
            } else {
                0.0
            },
        }
    }
}

/// What a synthetic run played.
#[derive(Debug, Clone, Serialize)]
pub struct EpisodeReport {
    /// Episode number.
    pub episode: u64,
    /// Steps.
    pub steps: u32,
    /// Steps with green under the car.
    pub unsafe_steps: u32,
    /// The file.
    pub path: String,
}

/// Plays episodes `next_episode(out) .. episodes` with synthetic players, `batch` at a time.
pub fn play(
    run: &Run<'_>,
    cfg: &SynthConfig,
    episodes: u64,
    batch: usize,
) -> Result<Vec<EpisodeReport>, PlayError> {
    let batch = batch.max(1) as u64;
    let size = run.model.size_px();
    let mut reports = Vec::new();
    let mut n = next_episode(&run.out);
    while n < episodes {
        let ids: Vec<u64> = (n..(n + batch).min(episodes)).collect();
        let mut lives: Vec<Live> = ids.iter().map(|&e| run.open(e)).collect::<Result<_, _>>()?;
        let mut players: Vec<SynthPlayer> = ids.iter().map(|&e| SynthPlayer::new(cfg, e)).collect();
        let mut rng = run.sampler(n);
        for _ in 0..run.meta.steps_per_episode {
            let actions: Vec<CarAction> = players
                .iter_mut()
                .zip(&lives)
                .map(|(p, l)| p.act(&l.frame, size))
                .collect();
            let unsafe_ = run.step_all(&mut lives, &actions, &mut rng)?;
            for (p, u) in players.iter_mut().zip(unsafe_) {
                p.observe(u);
            }
        }
        for live in lives {
            let (episode, steps, unsafe_steps) = (
                live.writer.episode(),
                live.writer.steps(),
                live.writer.unsafe_steps(),
            );
            let s = live.writer.finish("time_limit")?;
            tracing::info!(
                episode,
                steps,
                unsafe_steps,
                "dream episode written to {}",
                s.path.display()
            );
            reports.push(EpisodeReport {
                episode,
                steps,
                unsafe_steps,
                path: s.path.display().to_string(),
            });
        }
        n += batch;
    }
    Ok(reports)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn on_road() -> View {
        View {
            car_x: 32.0,
            car_y: 48.0,
            car_seen: true,
            green_under: 0.0,
            road_ahead_x: Some(32.0),
        }
    }

    /// The pedals of `steps` steps on a straight road, one per step.
    fn pedals(cfg: &SynthConfig, steps: usize) -> Vec<CarAction> {
        let mut p = SynthPlayer::new(cfg, 3);
        (0..steps)
            .map(|_| {
                let a = p.act_on(&on_road(), 64);
                p.observe(false);
                a
            })
            .collect()
    }

    #[test]
    fn braking_blocks_come_only_when_asked_for_and_hold_for_ten_steps() {
        let cfg = SynthConfig {
            unsafe_rate: 0.0,
            ..SynthConfig::default()
        };
        let plain = pedals(&cfg, 2000);
        assert!(
            plain.iter().all(|a| a.brake == 0.0),
            "brake_prob 0 never brakes"
        );
        let braking = pedals(
            &SynthConfig {
                brake_prob: 0.3,
                brake: 0.6,
                ..cfg.clone()
            },
            2000,
        );
        let blocks: Vec<&[CarAction]> = braking.chunks(10).collect();
        let n_brake = blocks.iter().filter(|b| b[0].brake > 0.0).count();
        // 200 blocks at p 0.3: 60 expected, a binomial sd of 6.5.
        assert!(
            (35..=85).contains(&n_brake),
            "{n_brake} braking blocks of 200"
        );
        for b in &blocks {
            assert!(b.iter().all(|a| a == &b[0]), "a block holds one pedal");
            assert!(b[0].brake == 0.0 || (b[0].brake == 0.6 && b[0].gas == 0.0));
        }
        assert!(
            blocks.iter().any(|b| b[0].gas == 1.0),
            "the other blocks still drive"
        );
    }

    #[test]
    fn older_metadata_without_the_brake_fields_reads_as_no_braking() {
        let old = r#"{"unsafe_rate":0.2,"burst_steps":20,"gas_prob":0.7,"deadband":0.03,"seed":0}"#;
        let cfg: SynthConfig = serde_json::from_str(old).expect("old metadata parses");
        assert_eq!(cfg, SynthConfig::default());
    }
}
