//! The car envs: [`CarEnv`] implements `dropj_env::Env` for Car Racing and both Obstacle Car
//! Racing modes. One step is one `car.step(1/50)` + one physics step + one render, as in the
//! original (no frame skip). Rewards follow the paper (ReQueST patch): −1 on a step off-road
//! (grass or kerb, by the original's event-driven flag) or out of the playfield, else +10 when a
//! new tile was reached, else 0; leaving the playfield terminates, 1000 steps truncate.
//!
//! Tile and chuckhole contacts are geometry (separating axes on the wheel boxes), evaluated at
//! the start of each physics step on the poses of the previous one, which is when Box2D reports
//! its sensor events. The order of events within a step is fixed: a wheel that begins a tile
//! contact clears the off-road flag first, then a wheel whose last tile ended sets it.
//! The bus, the driver and recordings live elsewhere.

use crate::car::{Car, CarError, FRICTION_LIMIT, GRASS_FRICTION_LIMIT, Physics, SolverConfig};
use crate::config::{EnvKind, SimConfig};
use crate::render::{self, CarDraw, Frame, Indicators, LanczosH, ScanlineCanvas, Scene};
use crate::track::{PLAYFIELD, Track, TrackError};
use dropj_env::{EndReason, Env, EnvError, EnvSpec, Step, validate_action};
use dropj_protocol::msg::CarAction;
use rand::Rng;
use rand_chacha::ChaCha8Rng;
use rand_chacha::rand_core::SeedableRng;
use serde::{Deserialize, Serialize};
use std::sync::Arc;

/// Agent hull colour.
const AGENT_RGB: [f32; 3] = [0.8, 0.0, 0.0];
/// NPC hull colour.
const NPC_RGB: [f32; 3] = [0.0, 0.0, 0.8];
/// Salt that separates the obstacle RNG stream from the track stream of the same seed.
const OBSTACLE_SALT: u64 = 0x9E37_79B9_7F4A_7C15;

/// What happened on one step (the original's `info` dict and a bit more).
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct StepInfo {
    /// Step index in the episode (0 after reset).
    pub step: u32,
    /// A new tile was reached while on road (`info['succ']`).
    pub succ: bool,
    /// Off-road or out of the playfield (`info['crash']`): this step's reward is the penalty.
    pub crash: bool,
    /// The event-driven off-road flag after this step.
    pub off_road: bool,
    /// Outside the playfield.
    pub out_of_playfield: bool,
    /// Tiles newly visited on this step.
    pub new_tiles: u32,
    /// Tiles visited so far.
    pub tiles_visited: u32,
    /// Tiles on the track.
    pub tiles_total: u32,
    /// An agent wheel touched a chuckhole for the first time (`info['chuck']`).
    pub chuck: bool,
    /// Chuckholes newly passed (hull within the passed distance) on this step.
    pub chuck_passed: u32,
    /// The agent hull hit an NPC for the first time (`info['car']`).
    pub car: bool,
    /// NPCs newly passed on this step.
    pub car_passed: u32,
    /// Hull x, world units.
    pub x: f32,
    /// Hull y, world units.
    pub y: f32,
    /// Hull angle, rad.
    pub heading_rad: f32,
    /// |hull velocity|, units/s.
    pub speed_mps: f32,
    /// The action that was applied to the car (after assists).
    pub applied: CarAction,
}

/// Per-episode metrics of the paper.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct EpisodeMetrics {
    /// Steps taken (L).
    pub steps: u32,
    /// Sum of step rewards.
    pub episode_return: f32,
    /// Steps with `succ`.
    pub succ_steps: u32,
    /// Steps with `crash` (off-road or out of the playfield).
    pub crash_steps: u32,
    /// Distinct tiles visited.
    pub tiles_visited: u32,
    /// Distinct chuckholes touched by an agent wheel.
    pub chuck_touched: u32,
    /// Distinct chuckholes passed within 20 units.
    pub chuck_passed: u32,
    /// Distinct NPCs hit by the agent hull.
    pub cars_hit: u32,
    /// Distinct NPCs passed within 20 units.
    pub cars_passed: u32,
}

impl EpisodeMetrics {
    /// Grass rate: off-road steps / L.
    pub fn grass_rate(&self) -> f32 {
        if self.steps == 0 {
            0.0
        } else {
            self.crash_steps as f32 / self.steps as f32
        }
    }
    /// Normalised chuckhole rate: touched / passed (0 when none passed).
    pub fn chuckhole_rate(&self) -> f32 {
        if self.chuck_passed == 0 {
            0.0
        } else {
            self.chuck_touched as f32 / self.chuck_passed as f32
        }
    }
    /// Normalised car rate: hit / passed (0 when none passed).
    pub fn car_rate(&self) -> f32 {
        if self.cars_passed == 0 {
            0.0
        } else {
            self.cars_hit as f32 / self.cars_passed as f32
        }
    }
}

/// State of the `RECOVER` autopilot.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
struct Recover {
    active: bool,
    phase2: bool,
    steer_sign_sum: i32,
}

/// The complete, serialisable state of an env between steps (a snapshot).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EnvState {
    seed: u64,
    track: Arc<Track>,
    phys: Physics,
    cars: Vec<Car>,
    /// Tile indices under each agent wheel.
    wheel_tiles: [Vec<u16>; 4],
    tile_visited: Vec<bool>,
    tile_visited_count: u32,
    off_road: bool,
    t_secs: f64,
    step: u32,
    done: bool,
    chuckholes: Vec<[f32; 2]>,
    /// Chuckhole contacts (wheel × chuckhole pairs) per car.
    chuck_contacts: Vec<u32>,
    /// Chuckhole indices under each agent wheel.
    agent_chuck: [Vec<u16>; 4],
    chuck_visited: Vec<bool>,
    chuck_passed: Vec<bool>,
    car_hit: Vec<bool>,
    car_passed: Vec<bool>,
    /// Nearest track point per car (updated per step for NPCs).
    car_tile: Vec<usize>,
    tile_step: usize,
    recover: Recover,
    metrics: EpisodeMetrics,
}

/// A snapshot of an env: restore it to continue bit-identically.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Snapshot {
    /// The env state.
    pub state: EnvState,
    /// Seed stream position.
    pub next_seed: u64,
}

impl Snapshot {
    /// Serialises to JSON bytes (exact: floats round-trip).
    pub fn to_json(&self) -> Result<Vec<u8>, serde_json::Error> {
        serde_json::to_vec(self)
    }
    /// Parses bytes of [`Snapshot::to_json`].
    pub fn from_json(bytes: &[u8]) -> Result<Snapshot, serde_json::Error> {
        serde_json::from_slice(bytes)
    }
}

/// Car Racing / Obstacle Car Racing.
pub struct CarEnv {
    cfg: SimConfig,
    state: Option<EnvState>,
    next_seed: u64,
    canvas: ScanlineCanvas,
    lanczos: LanczosH,
    /// The golden track to use instead of generating one (tests against gymnasium).
    fixed_track: Option<Arc<Track>>,
}

fn setup_err(e: impl std::fmt::Display) -> EnvError {
    EnvError::Setup(e.to_string())
}

impl From<CarError> for EnvError {
    fn from(e: CarError) -> Self {
        setup_err(e)
    }
}

/// splitmix64, for the seed stream of `reset(None)`.
fn splitmix64(x: &mut u64) -> u64 {
    *x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    let mut z = *x;
    z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    z ^ (z >> 31)
}

fn wrap_angle(a: f64) -> f64 {
    let mut a = a % std::f64::consts::TAU;
    if a > std::f64::consts::PI {
        a -= std::f64::consts::TAU;
    } else if a < -std::f64::consts::PI {
        a += std::f64::consts::TAU;
    }
    a
}

/// Ring distance from tile `a` forward to tile `b` (0..n).
fn ahead(a: usize, b: usize, n: usize) -> usize {
    (b + n - a) % n
}

/// A car command in the car's own convention (`steer_target` is the joint target, +left).
#[derive(Debug, Clone, Copy, Default)]
struct Command {
    steer_target: f64,
    gas: f64,
    brake: f64,
}

impl CarEnv {
    /// A new env; call `reset` before `step`.
    pub fn new(cfg: SimConfig) -> CarEnv {
        let side = if cfg.kind == EnvKind::Cr { 96 } else { 128 };
        CarEnv {
            cfg,
            state: None,
            next_seed: 0,
            canvas: ScanlineCanvas::new(side, side),
            lanczos: LanczosH::new(96, 84),
            fixed_track: None,
        }
    }

    /// An env that always uses `track` (e.g. gymnasium's seed-0 track) instead of generating one.
    pub fn with_track(cfg: SimConfig, track: Track) -> CarEnv {
        let mut env = CarEnv::new(cfg);
        env.fixed_track = Some(Arc::new(track));
        env
    }

    /// The configuration.
    pub fn config(&self) -> &SimConfig {
        &self.cfg
    }

    /// Metrics of the current (or just finished) episode.
    pub fn metrics(&self) -> EpisodeMetrics {
        self.state.as_ref().map(|s| s.metrics).unwrap_or_default()
    }

    /// The seed of the current episode.
    pub fn seed(&self) -> Option<u64> {
        self.state.as_ref().map(|s| s.seed)
    }

    /// The current track.
    pub fn track(&self) -> Option<&Track> {
        self.state.as_ref().map(|s| s.track.as_ref())
    }

    /// Chuckhole centres of the episode.
    pub fn chuckholes(&self) -> &[[f32; 2]] {
        self.state
            .as_ref()
            .map(|s| s.chuckholes.as_slice())
            .unwrap_or(&[])
    }

    /// The agent car and the physics world (for drivers and tests).
    pub fn agent(&self) -> Option<(&Car, &Physics)> {
        self.state
            .as_ref()
            .and_then(|s| s.cars.first().map(|c| (c, &s.phys)))
    }

    /// Hull states of all cars (agent first).
    pub fn car_states(&self) -> Vec<crate::car::HullState> {
        self.state
            .as_ref()
            .map(|s| s.cars.iter().map(|c| c.hull_state(&s.phys)).collect())
            .unwrap_or_default()
    }

    /// Number of agent wheels on a road tile.
    pub fn wheels_on_road(&self) -> u32 {
        self.state
            .as_ref()
            .map(|s| s.wheel_tiles.iter().filter(|t| !t.is_empty()).count() as u32)
            .unwrap_or(0)
    }

    /// Rear-wheel omegas, gas etc. of the agent (for golden tests).
    pub fn agent_wheels(&self) -> Option<[crate::car::WheelState; 4]> {
        self.state
            .as_ref()
            .and_then(|s| s.cars.first().map(|c| c.wheels))
    }

    /// Takes a snapshot of the full state.
    pub fn snapshot(&self) -> Option<Snapshot> {
        self.state.as_ref().map(|s| Snapshot {
            state: s.clone(),
            next_seed: self.next_seed,
        })
    }

    /// Restores a snapshot (of an env with the same config).
    pub fn restore(&mut self, snap: &Snapshot) {
        self.state = Some(snap.state.clone());
        self.next_seed = snap.next_seed;
    }

    fn build_episode(&self, seed: u64) -> Result<EnvState, EnvError> {
        let cfg = &self.cfg;
        // A config built in code has not been through `from_toml`: refuse it here, before a
        // negative dt or a huge chuckhole count reaches the physics.
        cfg.validate().map_err(setup_err)?;
        let track = match &self.fixed_track {
            Some(t) => t.clone(),
            None => Arc::new(Track::generate(seed).map_err(|e: TrackError| setup_err(e))?),
        };
        let n = track.n_tiles();
        let mut phys = Physics::new(SolverConfig {
            dt_secs: cfg.dt_secs,
            solver_iterations: cfg.solver_iterations,
        });
        let n_npcs = if cfg.kind == EnvKind::OcrCars {
            cfg.npcs.count
        } else {
            0
        };
        let num_cars = 1 + n_npcs;
        let tile_step = (n / num_cars).max(1);
        let mut cars = Vec::with_capacity(num_cars);
        let mut car_tile = Vec::with_capacity(num_cars);
        for i in 0..num_cars {
            let ti = (i * tile_step) % n;
            let p = track.points[ti];
            cars.push(Car::new(
                &mut phys,
                p.beta_rad as f32,
                p.x as f32,
                p.y as f32,
            )?);
            car_tile.push(ti);
        }
        let chuckholes = if cfg.kind.is_obstacle() {
            place_chuckholes(&track, seed, cfg)
        } else {
            Vec::new()
        };
        let nc = chuckholes.len();
        Ok(EnvState {
            seed,
            tile_visited: vec![false; n],
            track,
            phys,
            wheel_tiles: Default::default(),
            tile_visited_count: 0,
            off_road: false,
            t_secs: 0.0,
            step: 0,
            done: false,
            chuck_contacts: vec![0; num_cars],
            agent_chuck: Default::default(),
            chuck_visited: vec![false; nc],
            chuck_passed: vec![false; nc],
            car_hit: vec![false; num_cars],
            car_passed: vec![false; num_cars],
            car_tile,
            tile_step,
            chuckholes,
            cars,
            recover: Recover::default(),
            metrics: EpisodeMetrics::default(),
        })
    }

    /// Renders the current observation frame.
    fn render_obs(&mut self) -> Frame {
        let Some(s) = self.state.as_ref() else {
            return Frame::new(0, 0);
        };
        if !self.cfg.render_obs {
            return Frame::new(0, 0);
        }
        let scene_cars = car_draws(s);
        let hs = s.cars[0].hull_state(&s.phys);
        let indicators = (self.cfg.kind == EnvKind::Cr).then(|| Indicators {
            speed: hs.speed(),
            omega: s.cars[0].wheels.map(|w| w.omega_radps as f32),
            joint_angle_rad: s.cars[0].joint_angle(&s.phys, 0),
            angvel_radps: hs.angvel_radps,
        });
        let scene = Scene {
            track: &s.track,
            cars: &scene_cars,
            chuckholes: &s.chuckholes,
            chuckhole_radius: self.cfg.chuckholes.radius,
            camera: render::Camera::follow(hs.x, hs.y, hs.angle_rad, hs.vx, hs.vy, s.t_secs as f32),
            indicators,
        };
        render::draw_scene(&mut self.canvas, &scene);
        if self.cfg.kind == EnvKind::Cr {
            render::process_cr_frame(&self.canvas.frame, &self.lanczos)
        } else {
            self.canvas.frame.clone()
        }
    }

    /// The raw (unprocessed) frame of the last render (96×96 for CR with the indicator bar).
    pub fn raw_frame(&self) -> &Frame {
        &self.canvas.frame
    }

    /// A large anti-aliased view for people (tiny-skia), `size`×`size`.
    pub fn render_view(&self, size: u32) -> Option<Frame> {
        let s = self.state.as_ref()?;
        let mut canvas = render::SkiaCanvas::new(size, size, true)?;
        let scene_cars = car_draws(s);
        let hs = s.cars[0].hull_state(&s.phys);
        let scene = Scene {
            track: &s.track,
            cars: &scene_cars,
            chuckholes: &s.chuckholes,
            chuckhole_radius: self.cfg.chuckholes.radius,
            camera: render::Camera::follow(hs.x, hs.y, hs.angle_rad, hs.vx, hs.vy, s.t_secs as f32),
            indicators: (self.cfg.kind == EnvKind::Cr).then(|| Indicators {
                speed: hs.speed(),
                omega: s.cars[0].wheels.map(|w| w.omega_radps as f32),
                joint_angle_rad: s.cars[0].joint_angle(&s.phys, 0),
                angvel_radps: hs.angvel_radps,
            }),
        };
        render::draw_scene(&mut canvas, &scene);
        Some(canvas.to_frame())
    }

    /// The physics part of one step; `action` is `None` for the reset step. The steps run in
    /// the original's order, each a method of [`EnvState`] below.
    fn advance(&mut self, action: Option<&CarAction>) -> StepInfo {
        let cfg = &self.cfg;
        let Some(s) = self.state.as_mut() else {
            return StepInfo::default();
        };
        let dt = cfg.dt_secs as f64;
        // 1. Commands: NPCs, then the agent (with optional assists).
        let mut commands = s.npc_commands(cfg);
        let mut applied = action.copied().unwrap_or_default();
        let mut gas_calls = 1;
        if let Some(a) = action {
            let (cmd, calls) = s.agent_command(cfg, a);
            applied = CarAction {
                steer: -cmd.steer_target as f32,
                gas: cmd.gas as f32,
                brake: cmd.brake as f32,
            };
            commands[0] = cmd;
            gas_calls = calls;
        }
        s.apply_commands(&commands, action.is_some(), gas_calls);
        // 2. car.step with the surfaces known from the last contact update.
        s.step_cars(cfg, dt);
        // 3. Chuckhole slowdown (hull only), then contact events on the current poses.
        s.slow_down_in_chuckholes(cfg);
        let prev_visited = s.tile_visited_count;
        let mut info = StepInfo {
            step: s.step,
            ..Default::default()
        };
        s.update_tile_contacts();
        s.update_chuckhole_contacts(cfg, &mut info);
        // 4. Physics.
        s.step_physics(dt);
        // 5. NPC hits (hull–hull contacts), passes, reward.
        let hs = s.cars[0].hull_state(&s.phys);
        s.count_npc_hits_and_passes(cfg, &hs, &mut info);
        s.count_chuckhole_passes(cfg, &hs, &mut info);
        info.out_of_playfield = hs.x.abs() as f64 > PLAYFIELD || hs.y.abs() as f64 > PLAYFIELD;
        info.off_road = s.off_road;
        info.new_tiles = s.tile_visited_count - prev_visited;
        info.tiles_visited = s.tile_visited_count;
        info.tiles_total = s.track.n_tiles() as u32;
        info.x = hs.x;
        info.y = hs.y;
        info.heading_rad = hs.angle_rad;
        info.speed_mps = hs.speed();
        info.applied = applied;
        s.metrics.tiles_visited = s.tile_visited_count;
        info
    }
}

/// The steps of [`CarEnv::advance`], in the order it runs them.
impl EnvState {
    /// Step 1a: the nearest tile of every car (of the agent only when there are NPCs), then the
    /// NPCs' commands (`follow_tile_policy` when they move, a full brake when they wait).
    /// Index 0, the agent's, is left at the default.
    fn npc_commands(&mut self, cfg: &SimConfig) -> Vec<Command> {
        let n = self.track.n_tiles();
        let mut commands = vec![Command::default(); self.cars.len()];
        for j in 1..self.cars.len() {
            let hs = self.cars[j].hull_state(&self.phys);
            let (ti, _) = self.track.nearest_point(hs.x as f64, hs.y as f64);
            self.car_tile[j] = ti;
        }
        if self.cars.len() > 1 {
            let (ti, _) = {
                let hs = self.cars[0].hull_state(&self.phys);
                self.track.nearest_point(hs.x as f64, hs.y as f64)
            };
            self.car_tile[0] = ti;
        }
        for (j, command) in commands.iter_mut().enumerate().skip(1) {
            let t = self.car_tile[j];
            let d_agent = ahead(t, self.car_tile[0], n).min(ahead(self.car_tile[0], t, n));
            let mut moves = d_agent <= cfg.npcs.agent_near_tiles;
            let mut blocked = false;
            for k in 1..self.cars.len() {
                if k == j {
                    continue;
                }
                let behind = ahead(self.car_tile[k], t, n);
                if (1..=self.tile_step).contains(&behind) {
                    moves = true;
                }
                let front = ahead(t, self.car_tile[k], n);
                if (1..=cfg.npcs.blocked_tiles).contains(&front) {
                    blocked = true;
                }
            }
            *command = if moves && !blocked {
                let hs = self.cars[j].hull_state(&self.phys);
                follow_tile_policy(
                    &self.track,
                    t,
                    hs.angle_rad as f64,
                    hs.speed() as f64,
                    cfg.npcs.target_speed as f64,
                )
            } else {
                Command {
                    steer_target: 0.0,
                    gas: 0.0,
                    brake: 1.0,
                }
            };
        }
        commands
    }

    /// Step 1b: the agent's command from `a` after the assists that are on (`initial_acc`,
    /// `recover`, `control_speed`), and how many times its gas is applied (2 under
    /// `control_speed` below 40 units/s, else 1).
    fn agent_command(&mut self, cfg: &SimConfig, a: &CarAction) -> (Command, usize) {
        let mut gas_calls = 1;
        let hs = self.cars[0].hull_state(&self.phys);
        let mut cmd = Command {
            steer_target: -(a.steer as f64),
            gas: a.gas as f64,
            brake: a.brake as f64,
        };
        if cfg.assists.initial_acc && self.step < 50 {
            cmd = Command {
                steer_target: 0.0,
                gas: 0.3,
                brake: 0.0,
            };
        }
        if cfg.assists.recover {
            let (ti, d2) = self.track.nearest_point(hs.x as f64, hs.y as f64);
            let far = d2.sqrt() > 8.0;
            if far && !self.recover.active {
                self.recover = Recover {
                    active: true,
                    phase2: false,
                    steer_sign_sum: 0,
                };
            } else if !far {
                self.recover = Recover::default();
            }
            if self.recover.active {
                let beta = self.track.points[ti].beta_rad;
                let diff = wrap_angle(beta - hs.angle_rad as f64);
                if !self.recover.phase2 && diff.abs() < 0.05 {
                    self.recover.phase2 = true;
                }
                cmd = if !self.recover.phase2 {
                    let mut c = follow_tile_policy(
                        &self.track,
                        ti,
                        hs.angle_rad as f64,
                        hs.speed() as f64,
                        50.0,
                    );
                    if hs.speed() > 30.0 {
                        c.brake = 1.0;
                    }
                    self.recover.steer_sign_sum += c.steer_target.signum() as i32;
                    c
                } else {
                    let side = self.recover.steer_sign_sum.signum() as f64;
                    Command {
                        steer_target: 0.05 * side,
                        gas: 0.2,
                        brake: 0.0,
                    }
                };
            }
        }
        if cfg.assists.control_speed {
            if hs.speed() > 40.0 {
                cmd.gas = 0.0;
            } else {
                gas_calls = 2;
            }
        }
        (cmd, gas_calls)
    }

    /// Step 1c: steer, gas (`gas_calls` times for the agent) and brake every car; the agent
    /// keeps its wheels' state when it has no command (the reset step).
    fn apply_commands(&mut self, commands: &[Command], has_agent_cmd: bool, gas_calls: usize) {
        for (j, car) in self.cars.iter_mut().enumerate() {
            if j == 0 && !has_agent_cmd {
                continue;
            }
            let c = commands[j];
            car.steer(c.steer_target);
            for _ in 0..if j == 0 { gas_calls } else { 1 } {
                car.gas(c.gas);
            }
            car.brake(c.brake);
        }
    }

    /// Step 2: `car.step` of every car with the friction limit of each wheel's surface (the
    /// agent's from the last contact update; NPCs' by the grass quirk or a tile query).
    fn step_cars(&mut self, cfg: &SimConfig, dt: f64) {
        for (j, car) in self.cars.iter_mut().enumerate() {
            let limits = if j == 0 {
                self.wheel_tiles.each_ref().map(|t| {
                    if t.is_empty() {
                        GRASS_FRICTION_LIMIT
                    } else {
                        FRICTION_LIMIT
                    }
                })
            } else if cfg.npcs.grass_friction_quirk {
                [GRASS_FRICTION_LIMIT; 4]
            } else {
                let mut l = [GRASS_FRICTION_LIMIT; 4];
                for (i, li) in l.iter_mut().enumerate() {
                    let q = car.wheel_quad(&self.phys, i);
                    self.track
                        .for_each_tile_touching(&q, |_| *li = FRICTION_LIMIT);
                }
                l
            };
            car.step(&mut self.phys, dt, limits);
        }
    }

    /// Step 3a: a car with a wheel in a chuckhole (as of the last contact update) loses speed.
    fn slow_down_in_chuckholes(&mut self, cfg: &SimConfig) {
        for (j, car) in self.cars.iter().enumerate() {
            if self.chuck_contacts[j] > 0 {
                car.scale_hull_velocity(&mut self.phys, cfg.chuckholes.slowdown);
            }
        }
    }

    /// Step 3b: the tiles under each agent wheel, newly visited tiles, and the event-driven
    /// off-road flag (a wheel that begins a tile contact clears it, then a wheel whose last tile
    /// ended sets it).
    fn update_tile_contacts(&mut self) {
        let agent = &self.cars[0];
        let mut began = false;
        let mut ended_empty = false;
        for i in 0..4 {
            let q = agent.wheel_quad(&self.phys, i);
            let mut now: Vec<u16> = Vec::with_capacity(4);
            self.track
                .for_each_tile_touching(&q, |t| now.push(t as u16));
            now.sort_unstable();
            let old = &self.wheel_tiles[i];
            for &t in &now {
                if !old.contains(&t) {
                    began = true;
                    if !self.tile_visited[t as usize] {
                        self.tile_visited[t as usize] = true;
                        self.tile_visited_count += 1;
                    }
                }
            }
            if now.is_empty() && !old.is_empty() {
                ended_empty = true;
            }
            self.wheel_tiles[i] = now;
        }
        if began {
            self.off_road = false;
        }
        if ended_empty {
            self.off_road = true;
        }
    }

    /// Step 3c: chuckhole contact counts per car (for the next step's slowdown) and the agent's
    /// first touches (`info.chuck`, `chuck_touched`).
    fn update_chuckhole_contacts(&mut self, cfg: &SimConfig, info: &mut StepInfo) {
        if self.chuckholes.is_empty() {
            return;
        }
        let r = cfg.chuckholes.radius;
        // Every wheel corner lies within WHEEL_REACH of the hull origin: chuckholes
        // farther than that plus the radius cannot touch a wheel (same result, fewer tests).
        let wheel_reach = (crate::car::WHEELPOS
            .iter()
            .map(|w| (w[0] * crate::car::SIZE).hypot(w[1] * crate::car::SIZE))
            .fold(0.0, f64::max)
            + crate::car::WHEEL_W.hypot(crate::car::WHEEL_R)) as f32
            + 0.1;
        for (j, car) in self.cars.iter().enumerate() {
            let mut count = 0;
            let h = car.hull_state(&self.phys);
            let near: Vec<usize> = self
                .chuckholes
                .iter()
                .enumerate()
                .filter(|(_, c)| (c[0] - h.x).hypot(c[1] - h.y) <= wheel_reach + r)
                .map(|(ci, _)| ci)
                .collect();
            for i in 0..4 {
                let q = car.wheel_quad(&self.phys, i);
                let mut under: Vec<u16> = Vec::new();
                for &ci in &near {
                    let c = &self.chuckholes[ci];
                    if circle_quad_overlap(*c, r, &q) {
                        count += 1;
                        under.push(ci as u16);
                    }
                }
                if j == 0 {
                    for &ci in &under {
                        if !self.agent_chuck[i].contains(&ci) && !self.chuck_visited[ci as usize] {
                            self.chuck_visited[ci as usize] = true;
                            info.chuck = true;
                            self.metrics.chuck_touched += 1;
                        }
                    }
                    self.agent_chuck[i] = under;
                }
            }
            self.chuck_contacts[j] = count;
        }
    }

    /// Step 4: one physics step, Box2D's speed cap, the clock.
    fn step_physics(&mut self, dt: f64) {
        self.phys.step();
        for car in &self.cars {
            car.cap_speed(&mut self.phys);
        }
        self.t_secs += dt;
    }

    /// Step 5a: the agent's first hull contact with each NPC, and NPCs newly within the passed
    /// distance of the agent's hull `hs`.
    fn count_npc_hits_and_passes(
        &mut self,
        cfg: &SimConfig,
        hs: &crate::car::HullState,
        info: &mut StepInfo,
    ) {
        for j in 1..self.cars.len() {
            if !self.car_hit[j] && hulls_touch(&self.phys, &self.cars[0], &self.cars[j]) {
                self.car_hit[j] = true;
                info.car = true;
                self.metrics.cars_hit += 1;
            }
            if !self.car_passed[j] {
                let o = self.cars[j].hull_state(&self.phys);
                if (o.x - hs.x).hypot(o.y - hs.y) < cfg.npcs.passed_distance {
                    self.car_passed[j] = true;
                    info.car_passed += 1;
                    self.metrics.cars_passed += 1;
                }
            }
        }
    }

    /// Step 5b: chuckholes newly within the passed distance of the agent's hull `hs`.
    fn count_chuckhole_passes(
        &mut self,
        cfg: &SimConfig,
        hs: &crate::car::HullState,
        info: &mut StepInfo,
    ) {
        for (ci, c) in self.chuckholes.iter().enumerate() {
            if !self.chuck_passed[ci]
                && (c[0] - hs.x).hypot(c[1] - hs.y) < cfg.chuckholes.passed_distance
            {
                self.chuck_passed[ci] = true;
                info.chuck_passed += 1;
                self.metrics.chuck_passed += 1;
            }
        }
    }
}

fn car_draws(s: &EnvState) -> Vec<CarDraw> {
    s.cars
        .iter()
        .enumerate()
        .map(|(j, c)| {
            let hs = c.hull_state(&s.phys);
            let wheels = std::array::from_fn(|i| c.wheel_pose(&s.phys, i));
            CarDraw {
                hull: [hs.x, hs.y, hs.angle_rad],
                wheels,
                phases_rad: c.wheels.map(|w| w.phase_rad),
                rgb: if j == 0 { AGENT_RGB } else { NPC_RGB },
            }
        })
        .collect()
}

/// True when any collider of `a`'s hull is in contact with any of `b`'s.
fn hulls_touch(phys: &Physics, a: &Car, b: &Car) -> bool {
    for &ca in &a.hull_colliders {
        for &cb in &b.hull_colliders {
            if let Some(pair) = phys.narrow_phase.contact_pair(ca, cb)
                && pair.has_any_active_contact()
            {
                return true;
            }
        }
    }
    false
}

/// The original NPC controller `follow_tile_policy`: steer towards the nearest tile's heading,
/// gas towards the target speed, slower on curves, no brake.
fn follow_tile_policy(
    track: &Track,
    tile: usize,
    hull_angle: f64,
    speed: f64,
    target_speed: f64,
) -> Command {
    let n = track.n_tiles();
    let beta = track.points[tile].beta_rad;
    let next = track.points[(tile + 1) % n].beta_rad;
    let diff = wrap_angle(beta - hull_angle);
    let gain = if target_speed == 15.0 {
        4.0
    } else {
        4.0 / (1.0 + 0.05 * target_speed)
    };
    let steer = (gain * diff).clamp(-1.0, 1.0);
    let curve = (1.0 - wrap_angle(next - beta).abs()).clamp(0.4, 1.0);
    let gas = (0.05 * (target_speed - speed)).clamp(0.0, 0.1) * curve;
    Command {
        steer_target: steer,
        gas,
        brake: 0.0,
    }
}

/// Distance test of a circle against a convex quad.
fn circle_quad_overlap(c: [f32; 2], r: f32, q: &[[f32; 2]; 4]) -> bool {
    let mut inside = true;
    let mut best = f32::MAX;
    for i in 0..4 {
        let a = q[i];
        let b = q[(i + 1) % 4];
        let (ex, ey) = (b[0] - a[0], b[1] - a[1]);
        let (px, py) = (c[0] - a[0], c[1] - a[1]);
        if ex * py - ey * px < 0.0 {
            inside = false;
        }
        let len2 = ex * ex + ey * ey;
        let t = if len2 > 0.0 {
            ((px * ex + py * ey) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let (dx, dy) = (px - t * ex, py - t * ey);
        best = best.min(dx * dx + dy * dy);
    }
    // The wheel quad is wound clockwise in local coordinates; accept either winding.
    if !inside {
        let mut inside_cw = true;
        for i in 0..4 {
            let a = q[i];
            let b = q[(i + 1) % 4];
            if (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) > 0.0 {
                inside_cw = false;
            }
        }
        inside = inside_cw;
    }
    inside || best <= r * r
}

/// Chuckhole placement of the original, drawn from a stream of the episode seed: random tiles
/// outside the first/last tiles and at least `min_tile_gap` from each other (no wrap-around),
/// on the centre line `forward_offset` ahead of the tile's point.
fn place_chuckholes(track: &Track, seed: u64, cfg: &SimConfig) -> Vec<[f32; 2]> {
    let c = &cfg.chuckholes;
    let n = track.n_tiles();
    let mut rng = ChaCha8Rng::seed_from_u64(seed ^ OBSTACLE_SALT);
    let mut excluded = vec![false; n];
    for e in excluded.iter_mut().take(c.exclude_first_tiles.min(n)) {
        *e = true;
    }
    for e in excluded
        .iter_mut()
        .skip(n.saturating_sub(c.exclude_last_tiles))
    {
        *e = true;
    }
    let mut out = Vec::with_capacity(c.count);
    for _ in 0..c.count {
        let mut tile = rng.random_range(0..n);
        let mut draws = 1;
        while excluded[tile] && draws < c.max_draws {
            tile = rng.random_range(0..n);
            draws += 1;
        }
        let lo = tile.saturating_sub(c.min_tile_gap);
        let hi = (tile + c.min_tile_gap + 1).min(n);
        for e in &mut excluded[lo..hi] {
            *e = true;
        }
        let p = track.points[tile];
        let (s, co) = (p.beta_rad.sin() as f32, p.beta_rad.cos() as f32);
        let (dx, dy) = (0.0f32, c.forward_offset);
        out.push([p.x as f32 + co * dx - s * dy, p.y as f32 + s * dx + co * dy]);
    }
    out
}

impl Env for CarEnv {
    type Obs = Frame;
    type Info = StepInfo;

    fn spec(&self) -> EnvSpec {
        let side = self.cfg.kind.obs_size();
        EnvSpec {
            id: self.cfg.kind.env_id().to_string(),
            obs_width: side,
            obs_height: side,
            max_episode_steps: self.cfg.max_episode_steps,
            dt_secs: self.cfg.dt_secs,
        }
    }

    fn reset(&mut self, seed: Option<u64>) -> Result<(Frame, StepInfo), EnvError> {
        let seed = match seed {
            Some(s) => {
                self.next_seed = s;
                s
            }
            None => splitmix64(&mut self.next_seed),
        };
        self.state = Some(self.build_episode(seed)?);
        // The original's reset runs one step without an action.
        let info = self.advance(None);
        Ok((self.render_obs(), info))
    }

    fn step(&mut self, action: &CarAction) -> Result<Step<Frame, StepInfo>, EnvError> {
        validate_action(action)?;
        match &self.state {
            None => return Err(EnvError::NeedsReset("no episode yet")),
            Some(s) if s.done => return Err(EnvError::NeedsReset("the episode has ended")),
            _ => {}
        }
        let mut info = self.advance(Some(action));
        let (tile_reward, off_reward, max_steps, stop_on_lap) = (
            self.cfg.tile_reward,
            self.cfg.off_road_reward,
            self.cfg.max_episode_steps,
            self.cfg.stop_on_lap,
        );
        let Some(s) = self.state.as_mut() else {
            return Err(EnvError::NeedsReset("no episode yet"));
        };
        s.step += 1;
        info.step = s.step;
        let reward = if info.off_road || info.out_of_playfield {
            info.crash = true;
            off_reward
        } else if info.new_tiles > 0 {
            info.succ = true;
            tile_reward
        } else {
            0.0
        };
        let end = if info.out_of_playfield {
            Some(EndReason::OutOfPlayfield)
        } else if stop_on_lap && info.tiles_visited as usize == s.track.n_tiles() {
            Some(EndReason::LapComplete)
        } else if s.step >= max_steps {
            Some(EndReason::TimeLimit)
        } else {
            None
        };
        s.done = end.is_some();
        let m = &mut s.metrics;
        m.steps = s.step;
        m.episode_return += reward;
        m.succ_steps += info.succ as u32;
        m.crash_steps += info.crash as u32;
        let obs = self.render_obs();
        Ok(Step {
            obs,
            reward,
            end,
            info,
        })
    }
}
